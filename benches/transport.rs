//! One-way latency and throughput between two processes, for payloads from 1 KiB to
//! 16 MiB, through the runtime's iceoryx2 path, its zenoh TCP path, raw zenoh on the same
//! link, and a Unix-socket copy as the baseline, all in one run.
//!
//! The bench re-runs itself as the peer process. Latency is one-way: the sender stamps
//! CLOCK_MONOTONIC (shared by all processes of a host) just before sending, the peer
//! stamps it on receipt and answers with that stamp. Criterion reports the mean; the
//! table printed at the end (and written to `target/transport-bench.md`) has p50 and p99
//! from the same samples, throughput, and the ratios the README quotes.

use criterion::{BenchmarkId, Criterion};
use dallebot_shm::ipc::{Domain, StreamShape};
use dallebot_shm::net::{Net, NetConfig};
use dallebot_shm::wire::{WIRE_HEADER_LEN, WireEvent, WireHeader};
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use zenoh::Wait;

const SIZES: [(usize, &str); 5] = [
    (1024, "1 KiB"),
    (64 * 1024, "64 KiB"),
    (1_470_000, "1.47 MB (700x700 RGB)"),
    (4 << 20, "4 MiB"),
    (16 << 20, "16 MiB"),
];
const SAMPLES: usize = 300;
const THROUGHPUT_FRAMES: usize = 500;

fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec to write into.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A message as both ends see it: the send stamp in the first 8 bytes.
fn stamp(buf: &mut [u8], t: u64) {
    buf[..8].copy_from_slice(&t.to_le_bytes());
}

/// One transport, driver side: send a payload of `len` bytes, get the peer's receipt stamp.
trait Driver {
    fn ping(&mut self, len: usize) -> (u64, u64);
    /// Sends `n` payloads back to back; returns when the peer has received them all.
    fn burst(&mut self, len: usize, n: usize);
}

/// Sends `n` payloads keeping a few in flight: the peer answers each, and neither side
/// may fill the other's queue while it is itself blocked sending.
fn windowed(n: usize, mut send: impl FnMut() -> u64, mut receipt: impl FnMut() -> u64) {
    const WINDOW: usize = 4;
    let (mut sent, mut answered) = (0, 0);
    while answered < n {
        if sent < n && sent - answered < WINDOW {
            send();
            sent += 1;
        } else {
            receipt();
            answered += 1;
        }
    }
}

const PEER_ENV: &str = "DALLEBOT_BENCH_PEER";

/// Pins this process to one CPU (the driver to the first, the peer to the second), so that
/// the two sides of a measurement do not migrate between cores mid-sample.
fn pin_to(cpu: usize) {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cpus < 2 {
        return;
    }
    // SAFETY: a zeroed cpu_set_t is a valid empty set; the call only reads it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu % cpus, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

fn spawn_peer(kind: &str, arg: &str) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .env(PEER_ENV, format!("{kind} {arg}"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap()
}

fn wait_line(child: &mut Child) {
    let mut byte = [0u8; 1];
    let out = child.stdout.as_mut().unwrap();
    while out.read(&mut byte).unwrap() == 1 && byte[0] != b'\n' {}
}

// ---- iceoryx2 (the runtime's on-host path) ----

fn shape(len: usize) -> StreamShape {
    StreamShape {
        frame_capacity: len.max(64),
        depth: 8,
        subscribers: 1,
        loan_pool: 2,
    }
}

struct Iox {
    _domain: Domain,
    run: String,
    ping: dallebot_shm::ipc::Publisher,
    pong: dallebot_shm::ipc::Subscriber,
    peer: Child,
}

impl Iox {
    fn new(len: usize) -> Iox {
        let run = format!("bench{}", std::process::id());
        let domain = Domain::open(&run, "driver").unwrap();
        let ping = domain.publisher("bench/ping", shape(len)).unwrap();
        let pong = domain
            .subscriber("bench/pong", "pong", "bench", shape(64))
            .unwrap();
        let mut peer = spawn_peer("iox", &format!("{run} {len}"));
        wait_line(&mut peer);
        pong.connect(Duration::from_secs(10)).unwrap();
        ping.wait_for_subscribers(1, Duration::from_secs(10))
            .unwrap();
        Iox {
            _domain: domain,
            run,
            ping,
            pong,
            peer,
        }
    }

    fn send(&self, len: usize) -> u64 {
        let mut loan = self.ping.loan(len).unwrap();
        // The producer writes its frame in place, then sends.
        let bytes = loan.bytes_mut();
        for b in bytes.iter_mut() {
            b.write(7);
        }
        let t = now_ns();
        // SAFETY: every byte was written above; the stamp goes in the header.
        unsafe {
            loan.send(WireHeader {
                t,
                kind: dallebot_shm::wire::KIND_MESSAGE,
                type_hash: dallebot_shm::wire::type_hash("bench"),
                payload_len: len as u64,
                ..WireHeader::default()
            })
        }
        .unwrap();
        t
    }

    fn receipt(&self) -> u64 {
        loop {
            if let Some(WireEvent::Message(m)) =
                self.pong.recv_timeout(Duration::from_secs(5)).unwrap()
            {
                return m.header.time.t;
            }
        }
    }
}

impl Driver for Iox {
    fn ping(&mut self, len: usize) -> (u64, u64) {
        let t = self.send(len);
        (t, self.receipt())
    }
    fn burst(&mut self, len: usize, n: usize) {
        windowed(n, || self.send(len), || self.receipt());
    }
}

impl Drop for Iox {
    fn drop(&mut self) {
        let _ = self.peer.kill();
        let _ = self.peer.wait();
        let _ = Domain::remove(&self.run);
    }
}

fn iox_peer(run: &str, len: usize) {
    let domain = Domain::open(run, "peer").unwrap();
    let ping = domain
        .subscriber("bench/ping", "ping", "bench", shape(len))
        .unwrap();
    let pong = domain.publisher("bench/pong", shape(64)).unwrap();
    ping.connect(Duration::from_secs(10)).unwrap();
    println!("ready");
    pong.wait_for_subscribers(1, Duration::from_secs(10))
        .unwrap();
    loop {
        if let Ok(Some(WireEvent::Message(m))) = ping.recv_timeout(Duration::from_secs(30)) {
            let t = now_ns();
            // Touch the payload where it lies: zero-copy.
            std::hint::black_box(m.payload.last());
            let mut loan = pong.loan(8).unwrap();
            for b in loan.bytes_mut() {
                b.write(0);
            }
            // SAFETY: all 8 bytes written.
            unsafe {
                loan.send(WireHeader {
                    t,
                    kind: dallebot_shm::wire::KIND_MESSAGE,
                    type_hash: dallebot_shm::wire::type_hash("bench"),
                    payload_len: 8,
                    ..WireHeader::default()
                })
            }
            .unwrap();
        }
    }
}

// ---- zenoh: the runtime's path (wire frames) and raw puts on the same link ----

struct Zenoh {
    raw: bool,
    // Kept open for the publishers.
    _net: Net,
    publisher: dallebot_shm::net::NetPublisher,
    raw_publisher: zenoh::pubsub::Publisher<'static>,
    pong: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    peer: Child,
}

impl Zenoh {
    fn new(raw: bool) -> Zenoh {
        let port = 31000 + std::process::id() % 10000;
        let ep = format!("tcp/127.0.0.1:{port}");
        let net = Net::open(&NetConfig {
            router: true,
            listen: vec![ep.clone()],
            ..NetConfig::default()
        })
        .unwrap();
        let pong = net
            .session()
            .declare_subscriber("bench/pong")
            .wait()
            .unwrap();
        let mut peer = spawn_peer("zenoh", &ep);
        wait_line(&mut peer);
        net.wait_alive("dallebot-sub/bench/*", 1, Duration::from_secs(10))
            .unwrap();
        let publisher = net.publisher("bench/ping").unwrap();
        let raw_publisher = net
            .session()
            .declare_publisher("bench/raw")
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .express(true)
            .wait()
            .unwrap();
        while !raw_publisher.matching_status().wait().unwrap().matching() {
            std::thread::sleep(Duration::from_millis(5));
        }
        Zenoh {
            raw,
            _net: net,
            publisher,
            raw_publisher,
            pong,
            peer,
        }
    }

    fn send(&self, len: usize) -> u64 {
        if self.raw {
            let mut buf = vec![7u8; len + WIRE_HEADER_LEN];
            let t = now_ns();
            stamp(&mut buf, t);
            self.raw_publisher.put(buf).wait().unwrap();
            t
        } else {
            let payload = bytes::Bytes::from(vec![7u8; len]);
            let t = now_ns();
            let header = WireHeader {
                t,
                kind: dallebot_shm::wire::KIND_MESSAGE,
                type_hash: dallebot_shm::wire::type_hash("bench"),
                payload_len: len as u64,
                ..WireHeader::default()
            };
            self.publisher.send_parts(header, payload).unwrap();
            t
        }
    }

    fn receipt(&self) -> u64 {
        let s = self.pong.recv().unwrap();
        u64::from_le_bytes(s.payload().to_bytes()[..8].try_into().unwrap())
    }
}

impl Driver for Zenoh {
    fn ping(&mut self, len: usize) -> (u64, u64) {
        let t = self.send(len);
        (t, self.receipt())
    }
    fn burst(&mut self, len: usize, n: usize) {
        windowed(n, || self.send(len), || self.receipt());
    }
}

impl Drop for Zenoh {
    fn drop(&mut self) {
        let _ = self.peer.kill();
        let _ = self.peer.wait();
    }
}

fn zenoh_peer(ep: &str) {
    let net = Net::open(&NetConfig {
        connect: vec![ep.to_owned()],
        connect_timeout: Duration::from_secs(5),
        ..NetConfig::default()
    })
    .unwrap();
    // The runtime's subscriber parses wire frames; the raw one takes the bytes as they come.
    let sub = net
        .subscriber("bench/ping", "ping", "bench", "dallebot-sub/bench/peer")
        .unwrap();
    let raw = net
        .session()
        .declare_subscriber("bench/raw")
        .wait()
        .unwrap();
    let pong = std::sync::Arc::new(
        net.session()
            .declare_publisher("bench/pong")
            .wait()
            .unwrap(),
    );
    println!("ready");
    let raw_pong = pong.clone();
    std::thread::spawn(move || {
        while let Ok(s) = raw.recv() {
            let t = now_ns();
            std::hint::black_box(s.payload().to_bytes().len());
            raw_pong.put(t.to_le_bytes().to_vec()).wait().unwrap();
        }
    });
    loop {
        if let Ok(Some(ev)) = sub.recv_timeout(Duration::from_secs(30)) {
            let t = now_ns();
            std::hint::black_box(&ev);
            pong.put(t.to_le_bytes().to_vec()).wait().unwrap();
        }
    }
}

// ---- Unix socket: a copy through the kernel, the baseline ----

struct Unix {
    stream: UnixStream,
    peer: Child,
    path: std::path::PathBuf,
}

impl Unix {
    fn new() -> Unix {
        let path = std::env::temp_dir().join(format!("dallebot-bench-{}.sock", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let listener = UnixListener::bind(&path).unwrap();
        let peer = spawn_peer("unix", path.to_str().unwrap());
        let (stream, _) = listener.accept().unwrap();
        Unix { stream, peer, path }
    }

    fn send(&mut self, len: usize) -> u64 {
        let mut buf = vec![7u8; len + 8];
        let t = now_ns();
        buf[..8].copy_from_slice(&(len as u64).to_le_bytes());
        self.stream.write_all(&buf).unwrap();
        t
    }

    fn receipt(&mut self) -> u64 {
        let mut b = [0u8; 8];
        self.stream.read_exact(&mut b).unwrap();
        u64::from_le_bytes(b)
    }
}

impl Driver for Unix {
    fn ping(&mut self, len: usize) -> (u64, u64) {
        let t = self.send(len);
        (t, self.receipt())
    }
    fn burst(&mut self, len: usize, n: usize) {
        for _ in 0..n {
            self.send(len);
            self.receipt();
        }
    }
}

impl Drop for Unix {
    fn drop(&mut self) {
        let _ = self.peer.kill();
        let _ = self.peer.wait();
        let _ = std::fs::remove_file(&self.path);
    }
}

fn unix_peer(path: &str) {
    let mut s = UnixStream::connect(path).unwrap();
    let mut len = [0u8; 8];
    let mut buf = Vec::new();
    loop {
        if s.read_exact(&mut len).is_err() {
            return;
        }
        buf.resize(u64::from_le_bytes(len) as usize, 0);
        s.read_exact(&mut buf).unwrap();
        s.write_all(&now_ns().to_le_bytes()).unwrap();
    }
}

// ---- measurement ----

/// p50 of the runtime's zenoh path over p50 of raw zenoh, from messages sent alternately
/// through both on one session and link.
fn interleaved_zenoh_ratio(len: usize) -> f64 {
    let mut z = Zenoh::new(false);
    let (mut rt, mut raw) = (Vec::new(), Vec::new());
    for i in 0..2 * SAMPLES + 40 {
        z.raw = i % 2 == 1;
        let (sent, got) = z.ping(len);
        if i >= 40 {
            let us = got.saturating_sub(sent) as f64 / 1e3;
            if z.raw { raw.push(us) } else { rt.push(us) }
        }
    }
    rt.sort_by(f64::total_cmp);
    raw.sort_by(f64::total_cmp);
    percentile(&rt, 0.5) / percentile(&raw, 0.5)
}

struct Row {
    transport: &'static str,
    size: &'static str,
    p50_us: f64,
    p99_us: f64,
    frames_per_s: f64,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn measure(d: &mut dyn Driver, len: usize) -> (f64, f64, f64) {
    for _ in 0..20 {
        d.ping(len);
    }
    let mut lat: Vec<f64> = (0..SAMPLES)
        .map(|_| {
            let (sent, got) = d.ping(len);
            got.saturating_sub(sent) as f64 / 1e3
        })
        .collect();
    lat.sort_by(f64::total_cmp);
    let n = if len >= 4 << 20 {
        THROUGHPUT_FRAMES / 5
    } else {
        THROUGHPUT_FRAMES
    };
    let start = std::time::Instant::now();
    d.burst(len, n);
    let fps = n as f64 / start.elapsed().as_secs_f64();
    (percentile(&lat, 0.5), percentile(&lat, 0.99), fps)
}

/// Makes a driver for a payload length.
type MakeDriver = Box<dyn Fn(usize) -> Box<dyn Driver>>;

fn transports() -> Vec<(&'static str, MakeDriver)> {
    vec![
        (
            "iceoryx2 (runtime, event-driven)",
            Box::new(|len| Box::new(Iox::new(len)) as Box<dyn Driver>),
        ),
        (
            "zenoh TCP (runtime)",
            Box::new(|_| Box::new(Zenoh::new(false)) as Box<dyn Driver>),
        ),
        (
            "zenoh TCP (raw)",
            Box::new(|_| Box::new(Zenoh::new(true)) as Box<dyn Driver>),
        ),
        (
            "Unix socket copy",
            Box::new(|_| Box::new(Unix::new()) as Box<dyn Driver>),
        ),
    ]
}

fn main() {
    if let Ok(peer) = std::env::var(PEER_ENV) {
        pin_to(1);
        let mut parts = peer.split(' ');
        match (parts.next(), parts.next(), parts.next()) {
            (Some("iox"), Some(run), Some(len)) => iox_peer(run, len.parse().unwrap()),
            (Some("zenoh"), Some(ep), _) => zenoh_peer(ep),
            (Some("unix"), Some(path), _) => unix_peer(path),
            _ => panic!("bad peer spec {peer}"),
        }
        return;
    }
    pin_to(0);
    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(1));
    let mut rows = Vec::new();
    for (name, make) in transports() {
        let mut group = c.benchmark_group(format!("one-way latency/{name}"));
        for (len, label) in SIZES {
            let mut d = make(len);
            group.bench_with_input(BenchmarkId::from_parameter(label), &len, |b, &len| {
                b.iter_custom(|iters| {
                    (0..iters)
                        .map(|_| {
                            let (sent, got) = d.ping(len);
                            Duration::from_nanos(got.saturating_sub(sent))
                        })
                        .sum()
                })
            });
            let (p50, p99, fps) = measure(d.as_mut(), len);
            rows.push(Row {
                transport: name,
                size: label,
                p50_us: p50,
                p99_us: p99,
                frames_per_s: fps,
            });
        }
        group.finish();
    }
    c.final_summary();
    let zenoh_ratio = interleaved_zenoh_ratio(SIZES[2].0);
    let mut table = String::from(
        "| transport | payload | p50 one-way (us) | p99 one-way (us) | frames/s |\n|---|---|---:|---:|---:|\n",
    );
    for r in &rows {
        table.push_str(&format!(
            "| {} | {} | {:.1} | {:.1} | {:.0} |\n",
            r.transport, r.size, r.p50_us, r.p99_us, r.frames_per_s
        ));
    }
    let get = |t: &str, s: &str| {
        rows.iter()
            .find(|r| r.transport.starts_with(t) && r.size == s)
            .unwrap()
    };
    let frame = "1.47 MB (700x700 RGB)";
    let (iox, iox_small) = (get("iceoryx2", frame), get("iceoryx2", "1 KiB"));
    let zrt = get("zenoh TCP (runtime)", frame);
    table.push_str(&format!(
        "\nFor a 1.47 MB frame: iceoryx2 p50 {:.1} us, p99 {:.1} us; {:.2}x its 1 KiB p50; {:.0}x faster than the runtime's zenoh TCP path; {:.0} frames/s. The runtime's zenoh path takes {:.2}x the time of raw zenoh on the same link (p50s of alternating runtime and raw messages, so that machine noise falls on both alike).\n",
        iox.p50_us,
        iox.p99_us,
        iox.p50_us / iox_small.p50_us,
        zrt.p50_us / iox.p50_us,
        iox.frames_per_s,
        zenoh_ratio
    ));
    println!("\n{table}");
    let _ = std::fs::create_dir_all("target");
    let _ = std::fs::write("target/transport-bench.md", &table);
}
