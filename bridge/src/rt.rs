//! Realtime set-up of the thread that runs the control loop: memory locked (no page faults
//! in the loop), SCHED_FIFO, optional CPU affinity. Where the system does not permit one,
//! the loop still runs and the returned warnings say what to change.

/// What could not be set up, one sentence each, with the fix.
pub fn prepare(priority: i32, cpu: Option<usize>) -> Vec<String> {
    let mut warnings = Vec::new();
    // SAFETY: plain libc calls on the calling thread/process with valid arguments.
    unsafe {
        if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) != 0 {
            warnings.push(format!(
                "memory not locked ({}): page faults may stall the 1 kHz loop; raise the memlock limit (`ulimit -l unlimited`, or `memlock` in /etc/security/limits.conf)",
                std::io::Error::last_os_error()
            ));
        }
        let param = libc::sched_param {
            sched_priority: priority,
        };
        if libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) != 0 {
            warnings.push(format!(
                "no realtime priority (SCHED_FIFO {priority} not permitted): the loop may miss periods; allow it with `rtprio 99` for your group in /etc/security/limits.conf"
            ));
        }
        if let Some(cpu) = cpu.filter(|&c| c >= libc::CPU_SETSIZE as usize) {
            warnings.push(format!(
                "CPU {cpu} does not exist (at most {})",
                libc::CPU_SETSIZE - 1
            ));
        } else if let Some(cpu) = cpu {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            let rc = libc::pthread_setaffinity_np(
                libc::pthread_self(),
                std::mem::size_of::<libc::cpu_set_t>(),
                &set,
            );
            if rc != 0 {
                warnings.push(format!(
                    "could not pin the loop to CPU {cpu}: {}",
                    std::io::Error::from_raw_os_error(rc)
                ));
            }
        }
    }
    warnings
}

/// Undoes on the calling thread what [`prepare`] set on the thread that created it: normal
/// scheduling on every CPU (for the helper threads a realtime thread starts).
pub fn relax() {
    // SAFETY: plain libc calls on the calling thread with valid arguments.
    unsafe {
        let param = libc::sched_param { sched_priority: 0 };
        libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param);
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        let cpus = libc::sysconf(libc::_SC_NPROCESSORS_CONF).clamp(1, libc::CPU_SETSIZE as i64);
        for cpu in 0..cpus as usize {
            libc::CPU_SET(cpu, &mut set);
        }
        libc::pthread_setaffinity_np(
            libc::pthread_self(),
            std::mem::size_of::<libc::cpu_set_t>(),
            &set,
        );
    }
}
