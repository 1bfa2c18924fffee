//! Table I from the ratings: per method, the mean and standard deviation of its ratings in
//! each scene (over raters and the scene's initialisations) and the mean of those means, as
//! the paper computes its "Mean" column; the paper's figures beside; a bar chart of it.

use crate::store::Rating;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The scene a study folder belongs to: its name up to the first `-` (`dining-3` is an
/// initialisation of `dining`).
pub fn scene_of(folder: &str) -> &str {
    folder.split('-').next().unwrap_or(folder)
}

/// One cell: a method's ratings in one scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    pub method: String,
    pub scene: String,
    pub n: usize,
    pub mean: f64,
    /// The sample standard deviation (n - 1); 0 for a single rating.
    pub std: f64,
}

/// A method's row: its cells in scene order and the mean of their means.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub method: String,
    pub cells: Vec<Option<Cell>>,
    pub mean: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TableI {
    pub scenes: Vec<String>,
    pub rows: Vec<Row>,
    pub ratings: usize,
    pub raters: usize,
}

/// A method's row in the paper: its name, (mean, std) per scene, and the mean.
pub type PaperRow = (&'static str, [(f64, f64); 3], f64);

/// The paper's Table I: method, and mean (std) in the dining, office and fruit scenes, and
/// the mean.
pub const PAPER_TABLE_I: [PaperRow; 5] = [
    (
        "rand-no-coll",
        [(2.03, 1.34), (3.56, 2.01), (2.94, 2.01)],
        2.84,
    ),
    (
        "geometric",
        [(4.08, 2.27), (3.36, 2.01), (3.13, 1.82)],
        3.52,
    ),
    ("nf", [(3.87, 2.78), (6.54, 2.34), (7.45, 3.19)], 5.95),
    ("ar", [(4.88, 2.61), (7.37, 2.05), (9.59, 0.90)], 7.28),
    (
        "dall-e-bot",
        [(8.01, 2.03), (7.56, 2.02), (9.81, 0.52)],
        8.46,
    ),
];

/// The paper's scene for one of ours (`desk` is its office scene).
fn paper_column(scene: &str) -> Option<usize> {
    match scene {
        "dining" => Some(0),
        "desk" | "office" => Some(1),
        "fruit" => Some(2),
        _ => None,
    }
}

/// Table I of `ratings`: scenes and methods in sorted order, the paper's methods first in
/// its order.
pub fn table(ratings: &[Rating]) -> TableI {
    let mut scenes: Vec<String> = ratings
        .iter()
        .map(|r| scene_of(&r.scene).to_owned())
        .collect();
    scenes.sort();
    scenes.dedup();
    let mut methods: Vec<String> = ratings.iter().map(|r| r.method.clone()).collect();
    methods.sort_by_key(|m| {
        let paper = PAPER_TABLE_I.iter().position(|(p, ..)| p == m);
        (paper.unwrap_or(usize::MAX), m.clone())
    });
    methods.dedup();
    let rows = methods
        .iter()
        .map(|m| {
            let cells: Vec<Option<Cell>> = scenes
                .iter()
                .map(|s| {
                    let xs: Vec<f64> = ratings
                        .iter()
                        .filter(|r| &r.method == m && scene_of(&r.scene) == s)
                        .map(|r| r.rating as f64)
                        .collect();
                    (!xs.is_empty()).then(|| cell(m, s, &xs))
                })
                .collect();
            let means: Vec<f64> = cells.iter().flatten().map(|c| c.mean).collect();
            Row {
                method: m.clone(),
                mean: means.iter().sum::<f64>() / means.len().max(1) as f64,
                cells,
            }
        })
        .collect();
    let mut raters: Vec<&str> = ratings.iter().map(|r| r.rater.as_str()).collect();
    raters.sort();
    raters.dedup();
    TableI {
        scenes,
        rows,
        ratings: ratings.len(),
        raters: raters.len(),
    }
}

fn cell(method: &str, scene: &str, xs: &[f64]) -> Cell {
    let n = xs.len();
    let mean = xs.iter().sum::<f64>() / n as f64;
    let var = if n > 1 {
        xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64
    } else {
        0.0
    };
    Cell {
        method: method.to_owned(),
        scene: scene.to_owned(),
        n,
        mean,
        std: var.sqrt(),
    }
}

/// Table I as text, each method's row followed by the paper's where it has one.
pub fn text(t: &TableI) -> String {
    let mut out = format!(
        "Table I: ratings 1-10, mean ± std over raters and initialisations ({} ratings by {} raters)\n{:<14}",
        t.ratings, t.raters, "method"
    );
    for s in &t.scenes {
        out.push_str(&format!("{s:>16}"));
    }
    out.push_str(&format!("{:>8}\n", "mean"));
    for row in &t.rows {
        out.push_str(&format!("{:<14}", row.method));
        for c in &row.cells {
            let text = c.as_ref().map_or("-".to_owned(), |c| {
                format!("{:.2} ± {:.2} ({})", c.mean, c.std, c.n)
            });
            out.push_str(&format!("{text:>16}"));
        }
        out.push_str(&format!("{:>8.2}\n", row.mean));
        if let Some((_, paper, mean)) = PAPER_TABLE_I.iter().find(|(m, ..)| *m == row.method) {
            out.push_str(&format!("{:<14}", "  paper"));
            for s in &t.scenes {
                let text = paper_column(s).map_or(String::new(), |k| {
                    format!("{:.2} ± {:.2}    ", paper[k].0, paper[k].1)
                });
                out.push_str(&format!("{text:>16}"));
            }
            out.push_str(&format!("{mean:>8.2}\n"));
        }
    }
    out
}

/// A bar chart of the table (SVG): per scene a group of bars, one per method, with the
/// standard deviation as error bars.
pub fn plot(t: &TableI, path: &Path) -> Result<(), String> {
    let fail = |e: &dyn std::fmt::Display| format!("cannot draw `{}`: {e}", path.display());
    let width = 160 + 150 * t.scenes.len().max(1) as u32;
    let root = SVGBackend::new(path, (width, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    let groups = t.scenes.len().max(1);
    let methods = t.rows.len().max(1);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Ratings by method and scene (mean ± std)",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(40)
        // Room above 10 for the legend.
        .build_cartesian_2d(0f64..groups as f64, 0f64..12.5)
        .map_err(|e| fail(&e))?;
    let scenes = t.scenes.clone();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(groups * 2 + 1)
        .x_label_formatter(&|x| {
            let k = x.floor() as usize;
            let centred = (x - k as f64 - 0.5).abs() < 0.01;
            match scenes.get(k) {
                Some(s) if centred => s.clone(),
                _ => String::new(),
            }
        })
        .y_desc("rating")
        .draw()
        .map_err(|e| fail(&e))?;
    let bar = 0.8 / methods as f64;
    for (m, row) in t.rows.iter().enumerate() {
        let colour = Palette99::pick(m).to_rgba();
        let bars = row.cells.iter().enumerate().filter_map(|(s, c)| {
            let c = c.as_ref()?;
            let x0 = s as f64 + 0.1 + m as f64 * bar;
            Some((x0, c))
        });
        let series: Vec<(f64, Cell)> = bars.map(|(x, c)| (x, c.clone())).collect();
        chart
            .draw_series(series.iter().map(|(x0, c)| {
                Rectangle::new([(*x0, 0.0), (x0 + bar * 0.9, c.mean)], colour.filled())
            }))
            .map_err(|e| fail(&e))?
            .label(row.method.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], colour.filled()));
        chart
            .draw_series(series.iter().map(|(x0, c)| {
                let x = x0 + bar * 0.45;
                ErrorBar::new_vertical(
                    x,
                    (c.mean - c.std).max(0.0),
                    c.mean,
                    (c.mean + c.std).min(10.0),
                    BLACK.filled(),
                    6,
                )
            }))
            .map_err(|e| fail(&e))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| fail(&e))?;
    root.present().map_err(|e| fail(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(rater: &str, scene: &str, method: &str, rating: u8) -> Rating {
        Rating {
            rater: rater.into(),
            scene: scene.into(),
            method: method.into(),
            rating,
            at: String::new(),
        }
    }

    #[test]
    fn cells_pool_raters_and_initialisations_and_the_mean_is_of_the_scene_means() {
        let ratings = [
            r("a", "dining-1", "dall-e-bot", 8),
            r("b", "dining-2", "dall-e-bot", 10),
            r("a", "fruit-1", "dall-e-bot", 6),
            r("a", "dining-1", "geometric", 3),
            r("a", "dining-1", "mine", 5),
        ];
        let t = table(&ratings);
        assert_eq!(t.scenes, ["dining", "fruit"]);
        let methods: Vec<&str> = t.rows.iter().map(|r| r.method.as_str()).collect();
        assert_eq!(
            methods,
            ["geometric", "dall-e-bot", "mine"],
            "the paper's order, then others"
        );
        let d = &t.rows[1];
        let dining = d.cells[0].as_ref().unwrap();
        assert_eq!((dining.n, dining.mean), (2, 9.0));
        assert!(
            (dining.std - 2f64.sqrt()).abs() < 1e-12,
            "sample std of 8 and 10"
        );
        assert_eq!(d.cells[1].as_ref().unwrap().std, 0.0);
        assert_eq!(d.mean, (9.0 + 6.0) / 2.0);
        assert_eq!(t.rows[0].cells[1], None, "geometric was not rated on fruit");
        assert_eq!((t.ratings, t.raters), (5, 2));
        let text = text(&t);
        assert!(
            text.contains("9.00 ± 1.41 (2)") && text.contains("8.01 ± 2.03"),
            "{text}"
        );
    }

    #[test]
    fn the_plot_is_an_svg_with_a_bar_per_cell() {
        let dir = tempfile::tempdir().unwrap();
        let t = table(&[
            r("a", "dining-1", "dall-e-bot", 8),
            r("a", "desk-1", "nf", 4),
        ]);
        let path = dir.path().join("plot.svg");
        plot(&t, &path).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("dall-e-bot") && svg.contains("dining"));
    }
}
