//! The `shearlab` command: run scenes headless, check them, benchmark the core.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "shearlab", version, about = "A laboratory for shear banding in granular matter")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scene headless and write its outputs.
    Run {
        /// Scene file (RON, version 1).
        scene: PathBuf,
        /// Output directory (created; existing outputs of the same names are replaced).
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Worker threads for the force and integration loops (results do not depend on it).
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Parse a scene, build its state and print the time step and its critical limits.
    Check { scene: PathBuf },
    /// Throughput benchmark: particle-steps per second of a dense packing.
    Bench {
        /// Particle counts.
        #[arg(long, value_delimiter = ',', default_value = "1000,10000,50000")]
        sizes: Vec<usize>,
        /// Timed steps per run.
        #[arg(long, default_value_t = 2000)]
        steps: u64,
        /// Thread counts.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Also write the table as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run { scene, out, threads, quiet } => {
            let scene = shearlab::scene::Scene::load(&scene)?;
            let summary = shearlab::runner::run_scene(&scene, &out, threads, !quiet)?;
            println!("{}", serde_json::to_string_pretty(&summary)?);
            if let Some(e) = &summary.error {
                anyhow::bail!("the run stopped at step {}: {e} (outputs so far are in {})", summary.steps, out.display());
            }
            Ok(())
        }
        Command::Check { scene } => {
            let scene = shearlab::scene::Scene::load(&scene)?;
            let sim = scene.build(1)?;
            let c = sim.critical_time_step();
            println!("{}: {} particles, {} walls", scene.path.display(), sim.state.particles.len(), sim.state.walls.len());
            println!("time step {:e} s, {} steps for {:e} s", sim.state.dt, (scene.duration() / sim.state.dt).ceil(), scene.duration());
            if let Some(r) = c.rayleigh {
                println!("  Rayleigh step {r:e} s");
            }
            for l in &c.springs {
                println!("  {:e} s  {}", l.dt, l.mode);
            }
            Ok(())
        }
        Command::Bench { sizes, steps, threads, json } => {
            println!(
                "{:>8} {:>7} {:>7} {:>10} {:>16} {:>9} {:>9} {:>10}",
                "N", "threads", "steps", "wall [s]", "particle-steps/s", "contacts", "rebuilds", "bitwise=1T"
            );
            let mut all = vec![];
            for n in sizes {
                for row in shearlab::bench::run(n, steps, &threads).with_context(|| format!("benchmark at N = {n}"))? {
                    let same = row.matches_one_thread.map_or("-".to_string(), |b| if b { "yes".into() } else { "NO".into() });
                    println!(
                        "{:>8} {:>7} {:>7} {:>10.3} {:>16.3e} {:>9.2} {:>9} {:>10}",
                        row.particles,
                        row.threads,
                        row.steps,
                        row.wall_seconds,
                        row.particle_steps_per_second,
                        row.contacts_per_particle,
                        row.neighbour_rebuilds,
                        same
                    );
                    let st = &row.stages;
                    eprintln!(
                        "         stages [s]: kick-drift {:.3}  neighbours {:.3}  forces+kick {:.3}",
                        st.kick_drift_seconds, st.neighbour_seconds, st.force_seconds
                    );
                    all.push(row);
                }
            }
            if let Some(path) = json {
                shearlab::output::write_atomic(&path, serde_json::to_string_pretty(&all)?.as_bytes())?;
            }
            Ok(())
        }
    }
}
