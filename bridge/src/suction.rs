//! Suction I/O off the realtime thread. The realtime loop only writes the wanted suction
//! state to an atomic and reads the vacuum state from another; a thread of its own drives
//! the device, whose calls block: Franka's vacuum gripper (TCP) or a serial valve
//! controller with a small line protocol. (The simulated Panda simulates its cup itself.)

use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A suction device. Every call may block.
pub trait SuctionDevice: Send {
    /// Suction on; true once vacuum holds a part, false after `timeout` without.
    fn grip(&mut self, timeout: Duration) -> Result<bool, String>;
    /// Suction off (release the part).
    fn release(&mut self) -> Result<(), String>;
    /// Whether vacuum still holds a part.
    fn holding(&mut self) -> Result<bool, String>;
}

/// The wait-free hand-over between the realtime loop and the suction thread.
#[derive(Default)]
pub struct SuctionLink {
    want: AtomicBool,
    vacuum: AtomicBool,
    shutdown: AtomicBool,
    /// The last device error (read by the non-realtime side for reports).
    pub error: Mutex<Option<String>>,
}

impl SuctionLink {
    /// Realtime side: the wanted suction state.
    pub fn set_suction(&self, on: bool) {
        self.want.store(on, Ordering::Release);
    }

    /// Realtime side: whether vacuum holds a part.
    pub fn vacuum(&self) -> bool {
        self.vacuum.load(Ordering::Acquire)
    }
}

/// The thread that drives a suction device; stops (suction off) when dropped.
pub struct SuctionThread {
    pub link: Arc<SuctionLink>,
    handle: Option<JoinHandle<()>>,
}

impl SuctionThread {
    /// Drives `device`, checking vacuum every `poll` while suction is on.
    pub fn spawn(
        mut device: Box<dyn SuctionDevice>,
        grip_timeout: Duration,
        poll: Duration,
    ) -> std::io::Result<SuctionThread> {
        let link = Arc::new(SuctionLink::default());
        let shared = link.clone();
        let handle = std::thread::Builder::new()
            .name("suction".into())
            .spawn(move || {
                let link = shared;
                let mut on = false;
                let report =
                    |e: String| *link.error.lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
                while !link.shutdown.load(Ordering::Acquire) {
                    let want = link.want.load(Ordering::Acquire);
                    if want != on {
                        on = want;
                        let held = if on {
                            device.grip(grip_timeout)
                        } else {
                            device.release().map(|()| false)
                        };
                        match held {
                            Ok(h) => link.vacuum.store(h, Ordering::Release),
                            Err(e) => {
                                link.vacuum.store(false, Ordering::Release);
                                report(e);
                            }
                        }
                    } else if on {
                        match device.holding() {
                            Ok(h) => link.vacuum.store(h, Ordering::Release),
                            Err(e) => {
                                link.vacuum.store(false, Ordering::Release);
                                report(e);
                            }
                        }
                    }
                    std::thread::sleep(poll);
                }
                if on && let Err(e) = device.release() {
                    report(e);
                }
            })?;
        Ok(SuctionThread {
            link,
            handle: Some(handle),
        })
    }
}

impl Drop for SuctionThread {
    fn drop(&mut self) {
        self.link.shutdown.store(true, Ordering::Release);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// The serial valve's line protocol: one command per line, the holding query answered by
/// one line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ValveProtocol {
    pub baud: u32,
    pub on: String,
    pub off: String,
    pub query: String,
    /// The reply to `query` when vacuum holds a part (any other reply: not holding).
    pub holding_reply: String,
    /// How long to wait for a reply.
    pub reply_timeout_ms: u64,
}

impl Default for ValveProtocol {
    fn default() -> ValveProtocol {
        ValveProtocol {
            baud: 115_200,
            on: "SUCTION 1".into(),
            off: "SUCTION 0".into(),
            query: "VACUUM?".into(),
            holding_reply: "VACUUM 1".into(),
            reply_timeout_ms: 100,
        }
    }
}

/// A valve controller on a serial port.
pub struct SerialValve {
    port: BufReader<Box<dyn serialport::SerialPort>>,
    protocol: ValveProtocol,
}

impl SerialValve {
    pub fn open(path: &str, protocol: ValveProtocol) -> Result<SerialValve, String> {
        let port = serialport::new(path, protocol.baud)
            .timeout(Duration::from_millis(protocol.reply_timeout_ms))
            .open()
            .map_err(|e| format!("opening the valve controller at {path}: {e}"))?;
        Ok(SerialValve::on_port(port, protocol))
    }

    /// A valve on an open port (tests use a pseudo-terminal).
    pub fn on_port(port: Box<dyn serialport::SerialPort>, protocol: ValveProtocol) -> SerialValve {
        SerialValve {
            port: BufReader::new(port),
            protocol,
        }
    }

    fn send(&mut self, line: &str) -> Result<(), String> {
        let port = self.port.get_mut();
        port.write_all(line.as_bytes())
            .and_then(|()| port.write_all(b"\n"))
            .and_then(|()| port.flush())
            .map_err(|e| format!("writing `{line}` to the valve controller: {e}"))
    }
}

impl SuctionDevice for SerialValve {
    fn grip(&mut self, timeout: Duration) -> Result<bool, String> {
        let on = self.protocol.on.clone();
        self.send(&on)?;
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if self.holding()? {
                return Ok(true);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(false)
    }

    fn release(&mut self) -> Result<(), String> {
        let off = self.protocol.off.clone();
        self.send(&off)
    }

    fn holding(&mut self) -> Result<bool, String> {
        let query = self.protocol.query.clone();
        self.send(&query)?;
        let mut line = String::new();
        self.port
            .read_line(&mut line)
            .map_err(|e| format!("no reply from the valve controller to `{query}`: {e}"))?;
        Ok(line.trim() == self.protocol.holding_reply)
    }
}

/// Franka's vacuum gripper (through libfranka).
pub struct FrankaVacuum {
    pub gripper: dallebot_franka::VacuumGripper,
    /// Vacuum setpoint, in the gripper's units (per cent of the production profile).
    pub level: u8,
}

impl SuctionDevice for FrankaVacuum {
    fn grip(&mut self, timeout: Duration) -> Result<bool, String> {
        self.gripper
            .grip(self.level, timeout.as_millis() as u32)
            .map_err(|e| e.to_string())
    }

    fn release(&mut self) -> Result<(), String> {
        self.gripper.drop_off(1000).map_err(|e| e.to_string())
    }

    fn holding(&mut self) -> Result<bool, String> {
        let s = self.gripper.read_once().map_err(|e| e.to_string())?;
        Ok(s.in_control_range && s.part_present)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serialport::{SerialPort, TTYPort};
    use std::io::Read;

    /// A valve controller on the other end of a pseudo-terminal: answers the query with
    /// the state the last command set.
    fn controller(mut port: TTYPort) -> std::thread::JoinHandle<Vec<String>> {
        std::thread::spawn(move || {
            let mut seen = Vec::new();
            let mut on = false;
            let mut buffer = Vec::new();
            let mut byte = [0u8; 1];
            let start = Instant::now();
            while start.elapsed() < Duration::from_secs(5) {
                match port.read(&mut byte) {
                    Ok(1) if byte[0] == b'\n' => {
                        let line = String::from_utf8_lossy(&buffer).to_string();
                        buffer.clear();
                        match line.as_str() {
                            "SUCTION 1" => on = true,
                            "SUCTION 0" => on = false,
                            "VACUUM?" => {
                                let reply = if on { "VACUUM 1\n" } else { "VACUUM 0\n" };
                                port.write_all(reply.as_bytes()).unwrap();
                            }
                            "BYE" => break,
                            _ => {}
                        }
                        seen.push(line);
                    }
                    Ok(1) => buffer.push(byte[0]),
                    _ => {}
                }
            }
            seen
        })
    }

    #[test]
    fn the_serial_valve_speaks_its_line_protocol() {
        let (master, mut slave) = TTYPort::pair().expect("a pseudo-terminal");
        slave.set_timeout(Duration::from_millis(200)).unwrap();
        let mut master = master;
        master.set_timeout(Duration::from_millis(50)).unwrap();
        let answering = controller(master);
        let mut valve = SerialValve::on_port(Box::new(slave), ValveProtocol::default());
        assert!(valve.grip(Duration::from_secs(1)).unwrap());
        assert!(valve.holding().unwrap());
        valve.release().unwrap();
        assert!(!valve.holding().unwrap());
        valve.send("BYE").unwrap();
        let seen = answering.join().unwrap();
        assert_eq!(seen.first().map(String::as_str), Some("SUCTION 1"));
        assert!(seen.contains(&"SUCTION 0".to_string()));
    }

    /// A device whose vacuum drops after a number of holding checks.
    struct Leaky(u32);

    impl SuctionDevice for Leaky {
        fn grip(&mut self, _: Duration) -> Result<bool, String> {
            Ok(true)
        }
        fn release(&mut self) -> Result<(), String> {
            Ok(())
        }
        fn holding(&mut self) -> Result<bool, String> {
            self.0 = self.0.saturating_sub(1);
            if self.0 == 0 {
                Err("sensor unplugged".into())
            } else {
                Ok(true)
            }
        }
    }

    #[test]
    fn the_thread_relays_commands_and_vacuum_and_reports_errors() {
        let thread = SuctionThread::spawn(
            Box::new(Leaky(20)),
            Duration::from_millis(10),
            Duration::from_millis(1),
        )
        .unwrap();
        let link = thread.link.clone();
        assert!(!link.vacuum());
        link.set_suction(true);
        let wait = |f: &dyn Fn() -> bool| {
            let start = Instant::now();
            while !f() {
                assert!(start.elapsed() < Duration::from_secs(2));
                std::thread::sleep(Duration::from_millis(1));
            }
        };
        wait(&|| link.vacuum());
        // The sensor fails: vacuum is reported lost, with the reason.
        wait(&|| !link.vacuum());
        assert_eq!(
            link.error.lock().unwrap().as_deref(),
            Some("sensor unplugged")
        );
        drop(thread);
    }
}
