//! The commanded end-effector trajectory as CSV: `t,x,y,z,roll,pitch,yaw,suction`, seconds,
//! metres, radians and 0/1, with 12 decimals so that jerk survives finite differences.

use crate::robot::TraceSample;
use std::io::{self, Write};

pub const HEADER: &str = "t,x,y,z,roll,pitch,yaw,suction";

/// The end effector points down: roll pi, pitch 0.
pub const ROLL: f64 = std::f64::consts::PI;

/// Writes one sample; `tool_offset` lifts the tip to the commanded end-effector frame.
pub fn write_row(out: &mut impl Write, s: &TraceSample, tool_offset: f64) -> io::Result<()> {
    let p = &s.pose;
    writeln!(
        out,
        "{:.6},{:.12},{:.12},{:.12},{:.12},{:.12},{:.12},{}",
        s.t,
        p[0],
        p[1],
        p[2] + tool_offset,
        ROLL,
        0.0,
        p[3],
        u8::from(s.suction)
    )
}

/// Reads a trace back (for checks and plots).
pub fn parse(text: &str) -> Result<Vec<TraceSample>, String> {
    let mut lines = text.lines();
    if lines.next() != Some(HEADER) {
        return Err(format!("the first line is not `{HEADER}`"));
    }
    lines
        .enumerate()
        .map(|(i, line)| {
            let f: Vec<f64> = line
                .split(',')
                .map(|v| v.parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|e| format!("line {}: {e}", i + 2))?;
            if f.len() != 8 {
                return Err(format!("line {}: {} fields, expected 8", i + 2, f.len()));
            }
            Ok(TraceSample {
                t: f[0],
                pose: [f[1], f[2], f[3], f[6]],
                suction: f[7] != 0.0,
            })
        })
        .collect()
}
