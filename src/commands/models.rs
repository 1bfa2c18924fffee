//! `dallebot models`: the models folder's manifest, each file verified.

use anyhow::{Result, bail};
use dallebot_operators::models::{self, Models};
use dallebot_operators::onnx::{Model, Threads};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ModelsArgs {
    /// The models folder (default: DALLEBOT_MODELS, else ./models, else the source tree's).
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    /// Also load each model into ONNX Runtime and check its inputs and outputs.
    #[arg(long)]
    load: bool,
}

pub fn models(args: ModelsArgs) -> Result<()> {
    let dir = args.models.unwrap_or_else(models::default_dir);
    let m = Models::open(&dir)?;
    println!("models in {}", dir.display());
    let mut failed = 0;
    let entries = m.manifest.models.iter().map(|e| (e, true));
    for (e, is_model) in entries.chain(m.manifest.data.iter().map(|e| (e, false))) {
        let status = match m.verified(e) {
            Err(err) => Err(err.to_string()),
            Ok(_) if is_model && args.load => Model::load(&m, &e.name, Threads::default())
                .map(|_| "ok, loads and keeps its contract")
                .map_err(|err| err.to_string()),
            Ok(_) => Ok("ok"),
        };
        let kind = if is_model { "model" } else { "data" };
        match status {
            Ok(s) => println!(
                "  {:<24} {kind:<5} {:<40} {:<14} {s}",
                e.name, e.file, e.licence
            ),
            Err(why) => {
                failed += 1;
                println!(
                    "  {:<24} {kind:<5} {:<40} {:<14} FAILED",
                    e.name, e.file, e.licence
                );
                eprintln!("error: {why}");
            }
        }
    }
    if failed > 0 {
        bail!(
            "{failed} of the files in {} failed",
            dir.join(models::MANIFEST).display()
        );
    }
    Ok(())
}
