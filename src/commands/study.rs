//! `dallebot study`: the rating study (paper IV-B): `serve` shows the arrangements to raters
//! and stores their ratings in SQLite, `report` prints Table I and draws its plot.

use anyhow::{Context, Result, bail};
use dallebot_study::{server, store::Store, table};
use std::net::SocketAddr;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct StudyArgs {
    #[command(subcommand)]
    command: StudyCommand,
}

#[derive(clap::Subcommand)]
enum StudyCommand {
    /// Serve the rating page: each rater sees every image once, in an order of their own,
    /// without the method's name, and rates it 1 to 10.
    Serve {
        /// One folder per scene (`dining-1`, the part before `-` naming the scene), one image
        /// per method in it, named by the method (`dall-e-bot.png`).
        #[arg(long, value_name = "DIR")]
        scenes: PathBuf,
        /// The ratings database (SQLite; created when missing, continued when there).
        #[arg(long, default_value = "study.sqlite", value_name = "FILE")]
        db: PathBuf,
        /// Where to listen; another machine's or a phone's browser needs an address it can
        /// reach (the page has no login: anyone who reaches it can rate).
        #[arg(long, default_value = "127.0.0.1:8080", value_name = "ADDR:PORT")]
        bind: SocketAddr,
    },
    /// Print Table I from the ratings (mean ± std per method and scene, and the mean of the
    /// scenes' means), the paper's figures beside, and optionally draw it.
    Report {
        #[arg(long, default_value = "study.sqlite", value_name = "FILE")]
        db: PathBuf,
        /// Write the table as a bar chart (SVG).
        #[arg(long, value_name = "FILE.svg")]
        plot: Option<PathBuf>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
}

pub fn study(args: StudyArgs) -> Result<()> {
    match args.command {
        StudyCommand::Serve { scenes, db, bind } => {
            if !bind.ip().is_loopback() {
                eprintln!("warning: serving on {bind}: anyone who reaches it can rate");
            }
            server::serve(&scenes, &db, bind, |addr, n| {
                eprintln!(
                    "study: {n} images from {}; rate at http://{addr}/ (ratings in {}; Ctrl-C stops)",
                    scenes.display(),
                    db.display()
                );
            })?;
            Ok(())
        }
        StudyCommand::Report { db, plot, json } => {
            if !db.is_file() {
                bail!(
                    "--db {}: no such ratings database; `dallebot study serve` writes one",
                    db.display()
                );
            }
            let ratings = Store::open(&db)?.ratings()?;
            if ratings.is_empty() {
                bail!("--db {}: no ratings yet", db.display());
            }
            let t = table::table(&ratings);
            if json {
                println!("{}", serde_json::to_string_pretty(&t)?);
            } else {
                print!("{}", table::text(&t));
            }
            if let Some(p) = plot {
                table::plot(&t, &p)
                    .map_err(anyhow::Error::msg)
                    .context("--plot")?;
                eprintln!("wrote {}", p.display());
            }
            Ok(())
        }
    }
}
