//! Trajectory plots for reports: the commanded motion's position, and its velocity,
//! acceleration and jerk as fractions of the Panda's limits, over time, as inline SVG.

use crate::limits::CYCLE;
use crate::limits::{Differentiator, PANDA};
use crate::robot::TraceSample;
use serde::{Deserialize, Serialize};
use std::fmt::Write;

/// The trace reduced to one point per window: the pose at its end, and the largest
/// derivatives inside it (so that no peak is lost), as fractions of the Panda's limits
/// (translation, rotation).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Series {
    pub t: Vec<f64>,
    pub position: Vec<[f64; 4]>,
    pub suction: Vec<bool>,
    pub velocity: Vec<[f64; 2]>,
    pub acceleration: Vec<[f64; 2]>,
    pub jerk: Vec<[f64; 2]>,
}

/// Reduces a 1 kHz trace to windows of `window` samples.
pub fn series(trace: &[TraceSample], window: usize) -> Series {
    let mut s = Series::default();
    let Some(first) = trace.first() else { return s };
    let mut d = Differentiator::default();
    d.reset(first.pose);
    let fraction = |v: &[f64; 4], t: f64, r: f64| {
        [
            (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() / t,
            v[3].abs() / r,
        ]
    };
    let max2 = |a: [f64; 2], b: [f64; 2]| [a[0].max(b[0]), a[1].max(b[1])];
    let (mut v, mut a, mut j) = ([0.0; 2], [0.0; 2], [0.0; 2]);
    let mut previous = first.t;
    for (k, sample) in trace.iter().enumerate().skip(1) {
        let x = d.push(sample.pose, (sample.t - previous).max(CYCLE));
        previous = sample.t;
        let (l, r) = (PANDA.translation, PANDA.rotation);
        v = max2(v, fraction(&x.velocity, l.velocity, r.velocity));
        a = max2(a, fraction(&x.acceleration, l.acceleration, r.acceleration));
        j = max2(j, fraction(&x.jerk, l.jerk, r.jerk));
        if k % window.max(1) == 0 || k == trace.len() - 1 {
            s.t.push(sample.t);
            s.position.push(sample.pose);
            s.suction.push(sample.suction);
            s.velocity.push(v);
            s.acceleration.push(a);
            s.jerk.push(j);
            (v, a, j) = ([0.0; 2], [0.0; 2], [0.0; 2]);
        }
    }
    s
}

const W: f64 = 900.0;
const H: f64 = 150.0;
const LEFT: f64 = 60.0;

/// Four stacked panels: position; velocity, acceleration and jerk against the limits.
/// `fraction` is the share of the limits plans run at.
pub fn svg(s: &Series, fraction: f64) -> String {
    let mut out = String::new();
    let duration = s.t.last().copied().unwrap_or(1.0).max(1e-3);
    let x = |t: f64| LEFT + (W - LEFT - 10.0) * t / duration;
    let height = 4.0 * (H + 20.0) + 10.0;
    let _ = write!(
        out,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{height}\" font-family=\"sans-serif\" font-size=\"11\">"
    );
    position_panel(&mut out, s, &x, duration);
    for (k, (name, values)) in [
        ("velocity", &s.velocity),
        ("acceleration", &s.acceleration),
        ("jerk", &s.jerk),
    ]
    .into_iter()
    .enumerate()
    {
        let title = format!(
            "{name} / Panda limit: translation blue, rotation orange; red: limit; dashed: plan limit ({fraction})"
        );
        let top = panel(&mut out, k + 1, &title, 0.0, 1.1);
        let y = |v: f64| value_y(top, 0.0, 1.1, v);
        let ends = |v: f64| [(x(0.0), y(v)), (x(duration), y(v))];
        line(&mut out, ends(1.0), "#d00", "");
        line(&mut out, ends(fraction), "#888", "4 3");
        for (c, colour) in [(0, "#1f77b4"), (1, "#ff7f0e")] {
            let points = s.t.iter().zip(values.iter()).map(|(&t, v)| (x(t), y(v[c])));
            line(&mut out, points, colour, "");
        }
    }
    let _ = write!(
        out,
        "<text x=\"{LEFT}\" y=\"{}\">0 s</text><text x=\"{}\" y=\"{}\">{duration:.2} s</text></svg>",
        height - 1.0,
        W - 60.0,
        height - 1.0
    );
    out
}

/// Position: x, y, z in metres, with the spans of suction on shaded.
fn position_panel(out: &mut String, s: &Series, x: &dyn Fn(f64) -> f64, duration: f64) {
    let (lo, hi) = s
        .position
        .iter()
        .flat_map(|p| &p[..3])
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
    let (lo, hi) = if lo < hi { (lo, hi) } else { (0.0, 1.0) };
    let title = "position (m): x blue, y green, z red; grey: suction on";
    let top = panel(out, 0, title, lo, hi);
    let y = |v: f64| value_y(top, lo, hi, v);
    // Shade each span with suction on (one still on at the end runs to the end).
    let mut start = None;
    let on = s.suction.iter().chain(std::iter::once(&false));
    for (i, &on) in on.enumerate() {
        match (on, start) {
            (true, None) => start = Some(s.t[i]),
            (false, Some(t0)) => {
                let t1 = s.t.get(i).copied().unwrap_or(duration);
                let _ = write!(
                    out,
                    "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{H}\" fill=\"#ddd\"/>",
                    x(t0),
                    y(hi),
                    x(t1) - x(t0)
                );
                start = None;
            }
            _ => {}
        }
    }
    for (axis, colour) in [(0, "#1f77b4"), (1, "#2ca02c"), (2, "#d62728")] {
        let points =
            s.t.iter()
                .zip(&s.position)
                .map(|(&t, p)| (x(t), y(p[axis])));
        line(out, points, colour, "");
    }
}

/// Panel `k`'s frame, title and value range; returns its top edge.
fn panel(out: &mut String, k: usize, title: &str, lo: f64, hi: f64) -> f64 {
    let top = 10.0 + k as f64 * (H + 20.0);
    let _ = write!(
        out,
        "<rect x=\"{LEFT}\" y=\"{top}\" width=\"{}\" height=\"{H}\" fill=\"none\" stroke=\"#999\"/>",
        W - LEFT - 10.0
    );
    let _ = write!(
        out,
        "<text x=\"{}\" y=\"{}\">{title}</text>",
        LEFT + 5.0,
        top + 12.0
    );
    let _ = write!(
        out,
        "<text x=\"2\" y=\"{}\">{hi:.2}</text><text x=\"2\" y=\"{}\">{lo:.2}</text>",
        top + 10.0,
        top + H
    );
    top
}

/// Where value `v` of a panel with top edge `top` and range `lo..hi` is drawn.
fn value_y(top: f64, lo: f64, hi: f64, v: f64) -> f64 {
    top + H - H * (v - lo) / (hi - lo)
}

fn line(out: &mut String, points: impl IntoIterator<Item = (f64, f64)>, colour: &str, dash: &str) {
    let _ = write!(
        out,
        "<polyline fill=\"none\" stroke=\"{colour}\" stroke-dasharray=\"{dash}\" points=\""
    );
    for (px, py) in points {
        let _ = write!(out, "{px:.1},{py:.1} ");
    }
    out.push_str("\"/>");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_keep_the_peaks() {
        // Constant velocity 0.17 m/s in x (a tenth of the limit), then a jump.
        let mut trace: Vec<TraceSample> = (0..100)
            .map(|k| TraceSample {
                t: k as f64 * CYCLE,
                pose: [0.17 * k as f64 * CYCLE, 0.0, 0.0, 0.0],
                suction: k > 50,
            })
            .collect();
        trace[60].pose[0] += 0.0017;
        let s = series(&trace, 10);
        assert_eq!(s.t.len(), 10);
        assert!((s.velocity[2][0] - 0.1).abs() < 1e-9);
        // The jump at sample 60 and back shows in the windows ending at 60 and 70.
        assert!(
            s.velocity[5][0] > 1.0 && s.velocity[6][0] > 0.8,
            "{:?}",
            s.velocity
        );
        let svg = svg(&s, 0.5);
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 3 + 3 * 4);
    }
}
