//! The descriptor's commands: `dallebot validate`, `graph`, `schema` and `operators`.

use super::load;
use anyhow::Result;
use clap::ValueEnum;
use dallebot::graph;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ValidateArgs {
    file: PathBuf,
}

pub fn validate(args: ValidateArgs) -> Result<()> {
    let file = args.file;
    let df = load(&file, &[])?;
    let edges: usize = df.nodes.iter().map(|n| n.inputs.len()).sum();
    println!(
        "{}: valid: dataflow `{}`, {} nodes, {} connections",
        file.display(),
        df.name,
        df.nodes.len(),
        edges
    );
    Ok(())
}

#[derive(clap::Args)]
pub struct GraphArgs {
    file: PathBuf,
    #[arg(long, value_enum, default_value_t = GraphFormat::Mermaid)]
    format: GraphFormat,
}

#[derive(Clone, Copy, ValueEnum)]
enum GraphFormat {
    Mermaid,
    Dot,
}

pub fn graph(args: GraphArgs) -> Result<()> {
    let GraphArgs { file, format } = args;
    let df = load(&file, &[])?;
    print!(
        "{}",
        match format {
            GraphFormat::Mermaid => graph::mermaid(&df),
            GraphFormat::Dot => graph::dot(&df),
        }
    );
    Ok(())
}

pub fn operators() {
    let registry = dallebot::registry();
    for spec in registry.specs() {
        println!("{}  — {}", spec.name, spec.summary);
        let ports = |p: &[dallebot::node::PortSpec]| {
            p.iter()
                .map(|p| p.signature())
                .collect::<Vec<_>>()
                .join(", ")
        };
        if !spec.inputs.is_empty() {
            println!("    inputs:  {}", ports(&spec.inputs));
        }
        if !spec.outputs.is_empty() {
            println!("    outputs: {}", ports(&spec.outputs));
        }
        for p in &spec.params {
            let default = p
                .default
                .as_ref()
                .map(|d| format!(" (default {d})"))
                .unwrap_or_default();
            let bounds = p
                .bounds
                .map(|(lo, hi)| {
                    format!(
                        ", {} to {}",
                        dallebot::node::bound(lo),
                        dallebot::node::bound(hi)
                    )
                })
                .unwrap_or_default();
            println!(
                "    param {}: {}{bounds}{default} — {}",
                p.name,
                p.kind.name(),
                p.doc
            );
        }
    }
}
