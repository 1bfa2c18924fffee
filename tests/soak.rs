//! Which encrypted zenoh link holds: two daemons' routers exchange camera-sized frames both
//! ways at once, as a run across machines does, and every frame must arrive whole, in
//! order, with the digest plain TCP gives. `DALLEBOT_SOAK_FRAMES` sets the frames each way
//! (the default takes about a minute here; the README gives the ten-minute figure).

mod common;
use common::{certificates, free_ports};
use dallebot::shm::net::{Net, NetConfig, Tls};
use std::time::{Duration, Instant};

/// The size of the camera frames that broke zenoh 1.10's TLS link in a run of two daemons.
const FRAME: usize = 1_470_000;

/// Frames each way unless `DALLEBOT_SOAK_FRAMES` says otherwise.
fn frames() -> u64 {
    std::env::var("DALLEBOT_SOAK_FRAMES")
        .ok()
        .map(|n| n.parse().expect("DALLEBOT_SOAK_FRAMES is a number"))
        .unwrap_or(2600)
}

/// Bytes that do not compress, the same on every run.
fn block() -> Vec<u8> {
    let mut x = 0x9e37_79b9_7f4a_7c15u64;
    let mut b = Vec::with_capacity(FRAME);
    while b.len() < FRAME - 9 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        b.extend_from_slice(&x.to_le_bytes());
    }
    b.truncate(FRAME - 9);
    b
}

/// Frame `i` of `side`: its side and number, then `block` rotated by a stride of `i`.
fn frame(side: u8, i: u64, block: &[u8]) -> Vec<u8> {
    let k = (i as usize).wrapping_mul(7919) % block.len();
    let mut f = Vec::with_capacity(FRAME);
    f.push(side);
    f.extend_from_slice(&i.to_le_bytes());
    f.extend_from_slice(&block[k..]);
    f.extend_from_slice(&block[..k]);
    f
}

/// The digest of `n` frames each way as they should arrive: a's, then b's.
fn expected_digest(n: u64, block: &[u8]) -> String {
    let mut sides = Vec::new();
    for side in [b'a', b'b'] {
        let mut h = blake3::Hasher::new();
        for i in 0..n {
            h.update(&frame(side, i, block));
        }
        sides.push(h.finalize().to_hex().to_string());
    }
    sides.join("+")
}

/// Two routers joined by one `scheme` link (with `tls`), each sending `n` frames to the
/// other while receiving; the digest of what each received, and how long it took.
fn soak(
    scheme: &str,
    tls: Option<Tls>,
    n: u64,
    block: &[u8],
) -> Result<(String, Duration), String> {
    let ep = format!("{scheme}/127.0.0.1:{}", free_ports(1)[0]);
    let router = |listen: Vec<String>, connect: Vec<String>| {
        Net::open(&NetConfig {
            router: true,
            listen,
            connect,
            tls: tls.clone(),
            ..NetConfig::default()
        })
        .map_err(|e| e.to_string())
    };
    let a = router(vec![ep.clone()], vec![])?;
    let b = router(vec![], vec![ep.clone()])?;
    // Each side listens, then says so; seeing the other's token means its subscription
    // has arrived too.
    let inbox_a = a.listen("soak/b").map_err(|e| e.to_string())?;
    let inbox_b = b.listen("soak/a").map_err(|e| e.to_string())?;
    let _ta = a.announce("soak-ready/a").map_err(|e| e.to_string())?;
    let _tb = b.announce("soak-ready/b").map_err(|e| e.to_string())?;
    for s in [&a, &b] {
        s.wait_alive("soak-ready/*", 2, Duration::from_secs(20))
            .map_err(|e| format!("the link over {ep} did not form: {e}"))?;
    }
    let started = Instant::now();
    let digests = std::thread::scope(|scope| {
        for (net, side) in [(&a, b'a'), (&b, b'b')] {
            scope.spawn(move || {
                for i in 0..n {
                    net.put(&format!("soak/{}", side as char), frame(side, i, block))
                        .unwrap_or_else(|e| panic!("side {} frame {i}: {e}", side as char));
                }
            });
        }
        let receivers: Vec<_> = [(inbox_b, b'a'), (inbox_a, b'b')]
            .into_iter()
            .map(|(inbox, side)| {
                scope.spawn(move || -> Result<String, String> {
                    let mut h = blake3::Hasher::new();
                    for i in 0..n {
                        let (_, bytes) = inbox
                            .recv_timeout(Duration::from_secs(30))
                            .map_err(|e| e.to_string())?
                            .ok_or_else(|| {
                                format!("frame {i} from {} not there in 30 s", side as char)
                            })?;
                        if bytes != frame(side, i, block) {
                            return Err(format!(
                                "frame {i} from {} differs after {:.1?}: {} bytes, numbered {:?}",
                                side as char,
                                started.elapsed(),
                                bytes.len(),
                                bytes.get(..9),
                            ));
                        }
                        h.update(&bytes);
                    }
                    Ok(h.finalize().to_hex().to_string())
                })
            })
            .collect();
        receivers
            .into_iter()
            .map(|r| r.join().expect("a receiver panicked"))
            .collect::<Result<Vec<_>, _>>()
    })?;
    Ok((digests.join("+"), started.elapsed()))
}

#[test]
fn quic_with_mutual_tls_holds_the_soak_with_the_digest_of_plain_tcp() {
    let dir = tempfile::tempdir().unwrap();
    let (n, block) = (frames(), block());
    let expected = expected_digest(n, &block);
    let (tcp, tcp_took) = soak("tcp", None, n, &block).unwrap();
    assert_eq!(tcp, expected, "plain TCP");
    let tls = certificates(dir.path(), true);
    let (quic, quic_took) = soak("quic", Some(tls), n, &block).unwrap();
    assert_eq!(quic, expected, "QUIC");
    let mb = 2.0 * n as f64 * FRAME as f64 / 1e6;
    eprintln!(
        "{n} frames of {FRAME} bytes each way: TCP {tcp_took:.1?} ({:.0} MB/s), QUIC with mutual TLS {quic_took:.1?} ({:.0} MB/s)",
        mb / tcp_took.as_secs_f64(),
        mb / quic_took.as_secs_f64()
    );
}

#[test]
#[ignore = "zenoh 1.10.2's TLS link fails under this load within seconds (a damaged frame, a \
            stall, or an abort in rustls: eclipse-zenoh/zenoh#2557, concurrent read and write on \
            one rustls stream); run it by hand to see whether a newer zenoh holds: \
            DALLEBOT_SOAK_FRAMES=20000 cargo test --test soak -- --ignored"]
fn tls_holds_the_soak() {
    let dir = tempfile::tempdir().unwrap();
    let (n, block) = (frames(), block());
    let tls = certificates(dir.path(), false);
    let (digest, took) = soak("tls", Some(tls), n, &block).unwrap();
    assert_eq!(digest, expected_digest(n, &block));
    eprintln!("{n} frames each way over TLS in {took:.1?}");
}
