//! zenoh between machines: mutual TLS with certificates made here, a daemon of another
//! version, and a payload larger than the shared-memory frame capacity.

mod common;
use common::*;
use dallebot::shm::net::{Net, NetConfig, Tls};
use dallebot::shm::wire::WireEvent;
use dallebot::shm::{Envelope, Time, encode};
use std::time::Duration;

#[test]
fn streams_cross_mutual_tls_with_generated_certificates() {
    let dir = tempfile::tempdir().unwrap();
    let tls = certificates(dir.path(), true);
    let ep = format!("tls/127.0.0.1:{}", free_ports(1)[0]);
    let router = Net::open(&NetConfig {
        router: true,
        listen: vec![ep.clone()],
        tls: Some(tls.clone()),
        ..NetConfig::default()
    })
    .unwrap();
    let client = |tls: Option<Tls>| {
        Net::open(&NetConfig {
            connect: vec![ep.clone()],
            tls,
            connect_timeout: Duration::from_secs(3),
            ..NetConfig::default()
        })
    };
    let a = client(Some(tls.clone())).unwrap();
    let b = client(Some(tls.clone())).unwrap();
    let sub = b
        .subscriber("dallebot/t/n/out", "n/out", "f64", "dallebot-sub/t/x/b")
        .unwrap();
    a.wait_alive("dallebot-sub/t/x/*", 1, Duration::from_secs(5))
        .unwrap();
    let publ = a.publisher("dallebot/t/n/out").unwrap();
    let env = Envelope::new("n/out", 0, Time::at(3), encode(&4.5f64).unwrap());
    publ.send(&WireEvent::Message(env.clone())).unwrap();
    publ.send(&WireEvent::End).unwrap();
    assert_eq!(
        sub.recv_timeout(Duration::from_secs(5)).unwrap(),
        Some(WireEvent::Message(env))
    );
    assert_eq!(
        sub.recv_timeout(Duration::from_secs(5)).unwrap(),
        Some(WireEvent::End)
    );

    // Without a certificate the router does not let a client in.
    let err = client(None)
        .err()
        .expect("plain TCP to a TLS endpoint fails");
    assert!(err.to_string().contains(&ep), "{err}");
    drop(router);
}

#[test]
fn a_daemon_of_another_version_is_refused_by_name() {
    let ep = format!("127.0.0.1:{}", free_ports(1)[0]);
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("two.yaml");
    std::fs::write(
        &file,
        format!(
            "machines:\n  - name: a\n    endpoints: [tcp/{ep}]\n  - name: b\n    endpoints: [tcp/127.0.0.1:9]\nnodes:\n  - id: tick\n    operator: counter\n    machine: b\n    source: once\n"
        ),
    )
    .unwrap();
    // Machine a's "daemon" is a router that announces itself as another version.
    let router = Net::open(&NetConfig {
        router: true,
        listen: vec![format!("tcp/{ep}")],
        ..NetConfig::default()
    })
    .unwrap();
    let _old = router.announce("dallebot-daemon/a/0.0.1").unwrap();
    let o = dallebot(&["run", path_str(&file), "--fast"]);
    assert_clear_failure(
        &o,
        &[
            "the daemon on machine `a` is dallebot 0.0.1, this is",
            "install the same version on every machine",
        ],
    );
}

#[test]
fn a_payload_beyond_the_frame_capacity_names_the_setting() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("small.yaml");
    // Two processes; the estimate payload (16 bytes) does not fit 8-byte frames.
    std::fs::write(
        &file,
        "shm: { frame_capacity: 8 }\nnodes:\n  - id: v\n    operator: constant\n    source: once\n    params: { value: 4 }\n  - id: nw\n    operator: newton\n    inputs:\n      value: { from: v/value }\n      retry: { from: cv/retry, feedback: true }\n  - id: cv\n    operator: converged\n    inputs:\n      estimate: { from: nw/estimate }\n",
    )
    .unwrap();
    let o = dallebot(&["run", path_str(&file), "--fast", "--executor", "processes"]);
    assert_clear_failure(
        &o,
        &[
            "node `nw`",
            "exceeds the frame capacity of 8 bytes",
            "raise `shm.frame_capacity`",
        ],
    );
}
