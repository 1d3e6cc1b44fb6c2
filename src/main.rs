//! The `shearlab` command: run scenes headless, check them, benchmark the core.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use shearlab::analysis::specimen_band::{BandScore, specimen_of};
use shearlab::io::experiment_files::ExperimentSummary;
use shearlab::io::study_files::{self as study, SlicePlane, StudyOptions, StudyReport};

#[derive(Parser)]
#[command(name = "shearlab", version, about = "A laboratory for shear banding in granular matter")]
struct Cli {
    /// What to do; without one, the lab opens on its default scene.
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Open the interactive lab (the default): a window that runs a scene, colours its grains
    /// by any field, inspects REVs and replays saved runs.
    #[cfg(feature = "window")]
    Lab {
        /// Scene to open first.
        #[arg(default_value = shearlab::app::window::DEFAULT_SCENE)]
        scene: PathBuf,
        /// Runs started in the lab write into OUT/<scene name>/.
        #[arg(long, default_value = "out/lab")]
        out: PathBuf,
        /// Worker threads of the physics.
        #[arg(long, default_value_t = 1, value_parser = thread_count)]
        threads: usize,
        /// Open this run folder (made with `run … --save-states K`) for replay.
        #[arg(long)]
        replay: Option<PathBuf>,
        /// Play, click a grain, save a screenshot and a report into DIR, and exit (the window test).
        #[arg(long)]
        self_test: Option<PathBuf>,
    },
    /// Run a scene headless and write its outputs.
    Run {
        /// Scene file (RON, version 1).
        scene: PathBuf,
        /// Output directory (created). A folder holding another run's outputs is refused.
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Remove another run's outputs from the output directory first (only the files runs
        /// write: summary, CSVs, states, charts, recordings, experiment files).
        #[arg(long)]
        force: bool,
        /// Worker threads for the force and integration loops (results do not depend on it).
        #[arg(long, default_value_t = 1, value_parser = thread_count)]
        threads: usize,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// Record to this .rrd file (open it with `rerun FILE`, viewer 0.36).
        #[arg(long)]
        rrd: Option<PathBuf>,
        /// Record to a viewer started on this machine (`rerun` on PATH).
        #[arg(long)]
        spawn: bool,
        /// Record to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy.
        #[arg(long)]
        connect: Option<String>,
        /// Record every k-th output row (bounds the size of long runs).
        #[arg(long, default_value_t = 1)]
        record_every: u64,
        /// Log the contact force network on every k-th recorded frame.
        #[arg(long, default_value_t = 5)]
        contacts_every: u64,
        /// Per-grain field that colours the grains in the recording.
        #[arg(long, value_enum, default_value_t = shearlab::app::recording::ColorBy::Speed)]
        color_by: shearlab::app::recording::ColorBy,
        /// Save the whole state to DIR/states/ every K output rows (and at the end), for
        /// `shearlab homogenise` and later resumes.
        #[arg(long)]
        save_states: Option<u64>,
        /// Write DIR/checkpoint.json at the first output row after every T simulated seconds
        /// (`0.01`) or N steps (`20000steps`), for `shearlab resume DIR`. Ctrl-C, SIGTERM and
        /// SIGHUP always write one and end the run with its outputs so far.
        #[arg(long)]
        checkpoint_every: Option<shearlab::io::checkpoint::CheckpointEvery>,
    },
    /// Continue a run from its checkpoint (DIR/checkpoint.json, written by `run
    /// --checkpoint-every` or when a run was interrupted), appending to its outputs: the
    /// result is the uninterrupted run's, byte for byte (wall times aside).
    Resume {
        /// The run's output directory.
        run_dir: PathBuf,
        /// Worker threads (default: the run's; results do not depend on it).
        #[arg(long, value_parser = thread_count)]
        threads: Option<usize>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// REV field of saved states: one REV per grain with every norm of HOMOGENISATION.md §6,
    /// written to RUN_DIR/homogenise_step<N>_dr<DR>.csv (and, with --png, slice maps per norm).
    Homogenise {
        /// Output directory of a run made with --save-states.
        run_dir: PathBuf,
        /// Steps of the saved states to analyse (comma-separated).
        #[arg(long, value_delimiter = ',', required = true)]
        step: Vec<u64>,
        /// Reference step (displacements and rotations are measured from it); default:
        /// load_start_step of RUN_DIR/experiment.json, else 0.
        #[arg(long)]
        reference: Option<u64>,
        /// REV diameter as a multiple of the median grain diameter d50.
        #[arg(long, default_value_t = 2.5)]
        dr: f64,
        /// Also draw each norm over a slice of the specimen (PNG per step and norm).
        #[arg(long)]
        png: bool,
        /// Norms to draw (column names of the CSV); default: the overlays of HOMOGENISATION.md §6.
        #[arg(long, value_delimiter = ',')]
        quantity: Vec<String>,
        /// Slice plane of the maps (xz: across a plane-strain specimen).
        #[arg(long, value_enum, default_value_t = SlicePlane::Xz)]
        plane: SlicePlane,
        /// Band drawn on the maps: nx,ny,nz,offset,width (m); default: RUN_DIR/band.json if any.
        #[arg(long)]
        band: Option<String>,
    },
    /// Homogenisation studies of chapter 6 on a run's saved states, written to RUN_DIR/study/:
    /// time series in and out of the band, the REV-size sweep, the work split.
    Study {
        /// Output directory of a run made with --save-states.
        run_dir: PathBuf,
        #[command(subcommand)]
        what: StudyCommand,
        /// Reference step; default: load_start_step of RUN_DIR/experiment.json, else 0.
        #[arg(long, global = true)]
        reference: Option<u64>,
        /// The band: nx,ny,nz,offset,width (m); default: RUN_DIR/band.json.
        #[arg(long, global = true)]
        band: Option<String>,
        /// Step whose positions pick the REV centres; default: the last saved state.
        #[arg(long, global = true)]
        select_step: Option<u64>,
        /// Quantities to chart (CSV column names); the CSVs hold all of them.
        #[arg(long, value_delimiter = ',', global = true)]
        quantity: Vec<String>,
        /// Output directory; default RUN_DIR/study.
        #[arg(long, global = true)]
        out: Option<PathBuf>,
    },
    /// Shear-band analysis of a saved state of an experiment run, measured from the start of
    /// loading (experiment.json's load_start_step) or --reference: writes band.json, the
    /// profile, the polarisation and the slices into RUN_DIR/band_<step>/.
    Band {
        /// Output directory of an experiment run made with --save-states.
        run_dir: PathBuf,
        /// Step of the saved state to analyse.
        #[arg(long)]
        step: u64,
        /// Reference step; default: the start of loading.
        #[arg(long)]
        reference: Option<u64>,
        /// What marks the band: auto (broken bonds where bonds broke, else the local shear
        /// strain), rotation, dissipation, broken-bonds or strain.
        #[arg(long, value_enum, default_value_t = BandScore::Auto)]
        score: BandScore,
        /// Leave the grains within this many d50 of the loaded faces out of the vote (as a
        /// finished experiment run does; 0 keeps every grain).
        #[arg(long, default_value_t = shearlab::io::experiment_files::EXPERIMENT_BOUNDARY_D50)]
        boundary_d50: f64,
    },
    /// Times the all-grain REV field (one REV per grain) on a dense packing.
    BenchRev {
        #[arg(long, default_value_t = 6720)]
        grains: usize,
        /// Relaxation steps before the field is taken.
        #[arg(long, default_value_t = 300)]
        steps: u64,
        /// d_R / d50.
        #[arg(long, default_value_t = 2.5)]
        dr: f64,
        #[arg(long, value_delimiter = ',', default_value = "1,2", value_parser = thread_count)]
        threads: Vec<usize>,
    },
    /// Decode a recording and list its entities, components, rows and step ranges.
    Inspect { recording: PathBuf },
    /// Parse a scene, build its state and print the time step and its critical limits.
    Check { scene: PathBuf },
    /// Speed against accuracy: errors and cost of each time step and contact method on the
    /// Chung & Ooi test-1 impact (`--suite impact`: OUT/accuracy_impact.csv and two charts), or
    /// the Δt at which each scheme fails on MODEL.md §8's oscillators (`--suite limits`:
    /// OUT/accuracy_limits.csv, the trials and a chart), or the loading protocol of the reduced
    /// biaxial test against its converged run (`--suite biaxial`: OUT/accuracy_biaxial.csv, the
    /// curves and two charts).
    Accuracy {
        #[arg(long, value_enum, default_value_t = AccuracySuite::Impact)]
        suite: AccuracySuite,
        #[arg(long, default_value = "accuracy")]
        out: PathBuf,
        /// Grains of the dense confined packing of the limits suite.
        #[arg(long, default_value_t = 1000)]
        grains: usize,
        /// The scene of the biaxial suite (any scene with a Load stage).
        #[arg(long, default_value = "scenes/biaxial_unbonded_small.ron")]
        scene: PathBuf,
        /// Only these protocols of the biaxial suite, by label (e.g. `scene,step x2`); the
        /// errors need `converged` among them.
        #[arg(long, value_delimiter = ',')]
        only: Vec<String>,
    },
    /// Throughput benchmark: particle-steps per second of a dense packing.
    Bench {
        /// Particle counts.
        #[arg(long, value_delimiter = ',', default_value = "1000,10000,50000")]
        sizes: Vec<usize>,
        /// Timed steps per run.
        #[arg(long, default_value_t = 2000)]
        steps: u64,
        /// Thread counts.
        #[arg(long, value_delimiter = ',', default_value = "1,2", value_parser = thread_count)]
        threads: Vec<usize>,
        /// Also write the table as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Step these LAMMPS data files (the peers' periodic workload, ../shared/bench/peers/)
        /// instead of the walled packings of --sizes.
        #[arg(long, value_delimiter = ',')]
        data: Vec<PathBuf>,
        /// Skip timing the two running-limit estimates on the final state. The peers step at a
        /// fixed Δt and estimate nothing, and the fastest-mode estimate's Lanczos basis
        /// (~460 B per grain) would set the process's peak memory: `benches/peers.sh` passes it.
        #[arg(long)]
        no_estimates: bool,
    },
    /// Record the saved states of a run folder (RUN_DIR/states/: a run made with
    /// --save-states, or a LAMMPS run read in by `import lammps`) into an .rrd file.
    Record {
        run_dir: PathBuf,
        /// The scene of the run (its blueprint, walls and names).
        #[arg(long)]
        scene: PathBuf,
        /// The .rrd file to write (open it with `rerun FILE`, viewer 0.36).
        #[arg(long)]
        rrd: PathBuf,
        /// Log the contact force network on every k-th state.
        #[arg(long, default_value_t = 1)]
        contacts_every: u64,
        /// Per-grain field that colours the grains.
        #[arg(long, value_enum, default_value_t = shearlab::app::recording::ColorBy::Speed)]
        color_by: shearlab::app::recording::ColorBy,
    },
    /// Read another code's files into shearlab.
    Import {
        #[command(subcommand)]
        what: ImportCommand,
    },
    /// Write a scene for another code.
    Export {
        #[command(subcommand)]
        what: ExportCommand,
    },
}

#[derive(Subcommand)]
enum ExportCommand {
    /// A LAMMPS data file and input deck (DIR/data.lmp, DIR/in.shearlab) that step the scene's
    /// grains, walls and platens with the same laws as far as LAMMPS' pair granular allows, the
    /// remaining physics differences listed in the deck's header; the deck dumps into DIR/dumps/
    /// what `shearlab import lammps` reads.
    Lammps {
        scene: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Export this saved state of the scene's run (e.g. RUN/states/state_<step>.json, the
        /// start of loading) instead of the scene's initial state.
        #[arg(long)]
        state: Option<PathBuf>,
        /// Steps to run (default: the rest of the scene's duration).
        #[arg(long)]
        steps: Option<u64>,
        /// Dump every K steps (default: the scene's output interval).
        #[arg(long)]
        dump_every: Option<u64>,
    },
}

#[derive(Subcommand)]
enum ImportCommand {
    /// LAMMPS dumps (per-atom `dump custom` files, and per-pair `dump local` files with the
    /// contact forces, as the exported deck writes them) into RUN_DIR/states/, for homogenise,
    /// band, study, --rrd recordings and the lab's replay.
    Lammps {
        /// Per-atom dumps (columns id type radius mass x y z vx vy vz [omegax.. fx.. tqx..]).
        #[arg(required = true)]
        atoms: Vec<PathBuf>,
        /// Contact dumps, one per atom dump (default: each atom dump's name with `atoms`
        /// replaced by `pairs`, where that file exists).
        #[arg(long, num_args = 1..)]
        pairs: Vec<PathBuf>,
        /// The scene the deck was exported from: materials, walls and the step.
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// A LAMMPS data file (atom_style sphere, units si): writes a scene that runs its grains in
    /// its box, periodic on every axis, with the peers' benchmark material.
    LammpsData {
        file: PathBuf,
        /// The scene to write (default: the data file with `.ron`).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// A `--threads` value: 1 to [`shearlab::dem::sim::MAX_THREADS`].
fn thread_count(text: &str) -> Result<usize, String> {
    let max = shearlab::dem::sim::MAX_THREADS;
    match text.parse::<usize>() {
        Ok(n) if (1..=max).contains(&n) => Ok(n),
        _ => Err(format!("{text} is not a thread count in 1..={max}")),
    }
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum AccuracySuite {
    /// CO-T1: two glass spheres meeting head-on at 10 m/s each.
    Impact,
    /// Stability limits: an undamped Hertz pair, Table 5.1's over-damped pair, a bonded chain,
    /// membrane springs and a dense confined packing, each scheme run up to where the guard
    /// stops it.
    Limits,
    /// Verlet skin: the cost per step of each skin on the dense confined packing, and a check
    /// that the result does not change.
    Skin,
    /// Loading protocol: time step, strain rate and mass scaling of the reduced biaxial test,
    /// each loading the same prepared specimen, against the converged run (about 15 minutes).
    Biaxial,
    /// The baseline this project replaces: rapier's rigid-body impulse solver on the CO-T1
    /// impact and on a pile at rest, beside shearlab's soft contacts.
    Rapier,
}

#[derive(Subcommand)]
enum StudyCommand {
    /// Mean norms of REVs inside vs outside the band over every saved state (Figs 6.4, 6.8–6.10).
    Series {
        /// REV diameters d_R/d50 (comma-separated, e.g. 2.2,3.0,3.7).
        #[arg(long, value_delimiter = ',', default_value = "2.5")]
        dr: Vec<f64>,
        /// REVs per side.
        #[arg(long, default_value_t = 15)]
        revs: usize,
    },
    /// Mean norms of REVs in the band vs REV size d_R/d50 (Fig 6.7).
    Sweep {
        /// Step to analyse; default: the last saved state.
        #[arg(long)]
        step: Option<u64>,
        /// REVs in the band.
        #[arg(long, default_value_t = 15)]
        revs: usize,
        #[arg(long, default_value_t = 2.0)]
        from: f64,
        #[arg(long, default_value_t = 12.0)]
        to: f64,
        #[arg(long, default_value_t = 0.5)]
        by: f64,
    },
    /// Work split W_sf, W_mp, W_ms of REVs in and out of the band (Figs 6.5, 6.13).
    Work {
        /// Step to analyse; default: the last saved state.
        #[arg(long)]
        step: Option<u64>,
        /// d_R/d50.
        #[arg(long, default_value_t = 2.5)]
        dr: f64,
        /// REVs per side.
        #[arg(long, default_value_t = 36)]
        revs: usize,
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

/// Lets a listing command end quietly when its reader goes away (`shearlab inspect … | head`),
/// as Unix tools do: Rust ignores SIGPIPE, so `println!` to a closed pipe panicked. Only for
/// commands that write nothing but their listing: a run must not die before its outputs.
fn end_quietly_on_a_closed_pipe() {
    #[cfg(all(unix, feature = "ecs"))]
    // SAFETY: restores the default disposition of one signal before any thread is started.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn run(cli: Cli) -> Result<()> {
    #[cfg(feature = "window")]
    let command = cli.command.unwrap_or(Command::Lab {
        scene: shearlab::app::window::DEFAULT_SCENE.into(),
        out: "out/lab".into(),
        threads: 1,
        replay: None,
        self_test: None,
    });
    #[cfg(not(feature = "window"))]
    let command = cli.command.context("no command given (this build has no lab window); see --help")?;
    match command {
        #[cfg(feature = "window")]
        Command::Lab { scene, out, threads, replay, self_test } => {
            if let Some(dir) = &self_test {
                std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
            }
            let scenes_dir = scene.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(std::path::Path::new(".")).to_path_buf();
            shearlab::app::window::run_lab(shearlab::app::window::LabOptions {
                scene,
                scenes_dir,
                out_root: out,
                threads,
                replay,
                self_test,
            })
            .map_err(anyhow::Error::msg)
        }
        Command::Run {
            scene,
            out,
            force,
            threads,
            quiet,
            rrd,
            spawn,
            connect,
            record_every,
            contacts_every,
            color_by,
            save_states,
            checkpoint_every,
        } => {
            use shearlab::app::recording::{RecordingOptions, Sink};
            let scene = shearlab::io::scene::Scene::load(&scene)?;
            shearlab::io::run_files::claim_run_dir(&out, force).map_err(anyhow::Error::msg)?;
            let mut app = shearlab::app::runner::headless_app(&scene, &out, threads, !quiet)?;
            shearlab::app::runner::checkpoint_every(&mut app, checkpoint_every);
            interruptible(&mut app)?;
            let sinks: Vec<Sink> =
                [rrd.map(Sink::File), spawn.then_some(Sink::Spawn), connect.map(Sink::Connect)].into_iter().flatten().collect();
            if sinks.len() > 1 {
                anyhow::bail!("choose one of --rrd, --spawn, --connect");
            }
            if let Some(sink) = sinks.into_iter().next() {
                shearlab::app::recording::attach(
                    &mut app,
                    &scene,
                    RecordingOptions { sink, every: record_every, contact_every: contacts_every, color_by },
                )?;
            }
            if let Some(every) = save_states {
                shearlab::app::runner::save_states(&mut app, &out, every);
            }
            finish_run(app, &out)
        }
        Command::Resume { run_dir, threads, quiet } => {
            let (mut app, resumed) = shearlab::app::runner::resume_app(&run_dir, threads, !quiet)?;
            eprintln!("resuming {} at step {} ({})", run_dir.display(), resumed.step, resumed.scene.path.display());
            if let Some(cp) = &resumed.recording {
                let file = shearlab::app::recording::attach_resumed(&mut app, &resumed.scene, cp, resumed.step)?;
                eprintln!("recording continues in {} (same recording id as {})", file.display(), cp.file.display());
            }
            interruptible(&mut app)?;
            finish_run(app, &run_dir)
        }
        Command::Homogenise { run_dir, step, reference, dr, png, quantity, plane, band } => {
            let (report, fields) = study::run_field(&run_dir, &step, dr, reference)?;
            let mut report = report;
            if png {
                let maps = study::field_slices(&run_dir, &fields, dr, &quantity, plane, band.as_deref())?;
                report.files.extend(maps.files);
                report.notes.extend(maps.notes);
            }
            print_report(&report);
            Ok(())
        }
        Command::Study { run_dir, what, reference, band, select_step, quantity, out } => {
            let mut opts = StudyOptions { reference, band, select_step, revs: 0, quantities: quantity, out };
            let report = match what {
                StudyCommand::Series { dr, revs } => {
                    opts.revs = revs;
                    study::run_series(&run_dir, &dr, &opts)?
                }
                StudyCommand::Sweep { step, revs, from, to, by } => {
                    opts.revs = revs;
                    study::run_sweep(&run_dir, step, &shearlab::analysis::study::sweep_ratios(from, to, by)?, &opts)?
                }
                StudyCommand::Work { step, dr, revs } => {
                    opts.revs = revs;
                    study::run_work(&run_dir, step, dr, &opts)?
                }
            };
            print_report(&report);
            Ok(())
        }
        Command::Band { run_dir, step, reference, score, boundary_d50 } => {
            let reference = match reference {
                Some(r) => r,
                None => ExperimentSummary::read(&run_dir)
                    .map_err(anyhow::Error::msg)
                    .context("not a finished experiment run; give --reference")?
                    .load_start_step
                    .with_context(|| {
                        format!("{}: load_start_step is missing; give --reference", run_dir.join("experiment.json").display())
                    })?,
            };
            let (r, c) = (study::load_state(&run_dir, reference)?, study::load_state(&run_dir, step)?);
            let (material, plane_strain) = specimen_of(&r, &c);
            let out = run_dir.join(format!("band_{step}"));
            let (summary, files) = shearlab::io::band_files::analyse_band(&r, &c, material, plane_strain, &out, score, boundary_d50)
                .map_err(anyhow::Error::msg)?;
            // Sorted keys, as the same summary reads in experiment.json.
            println!("{}", serde_json::to_string_pretty(&serde_json::to_value(&summary)?)?);
            println!("wrote {} files into {}", files.len(), out.display());
            Ok(())
        }
        Command::BenchRev { grains, steps, dr, threads } => {
            println!("{:>8} {:>7} {:>6} {:>13} {:>10} {:>9}", "N", "threads", "d_R/d50", "members/REV", "degenerate", "time [s]");
            for r in shearlab::app::bench::rev_field_bench(grains, steps, dr, &threads)? {
                println!(
                    "{:>8} {:>7} {:>6} {:>13.1} {:>10} {:>9.3}",
                    r.particles, r.threads, r.ratio, r.mean_members, r.degenerate, r.seconds
                );
            }
            Ok(())
        }
        Command::Inspect { recording } => {
            end_quietly_on_a_closed_pipe();
            let contents = shearlab::app::recording::read_recording(&recording)?;
            println!("{}: {} bytes, {} entities", recording.display(), contents.bytes, contents.entities.len());
            for (path, e) in &contents.entities {
                let steps = e.steps.map_or("static".to_string(), |(a, b)| format!("steps {a}..{b}"));
                println!("  {path:<32} {:>6} rows  {steps:<18} {}", e.rows, e.components.iter().cloned().collect::<Vec<_>>().join(", "));
            }
            Ok(())
        }
        Command::Check { scene } => {
            end_quietly_on_a_closed_pipe();
            let scene = shearlab::io::scene::Scene::load(&scene)?;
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
            for r in sim.state.median_restitutions(sim.pair_table()) {
                let e = r.restitution.map_or("falls with the impact speed (constant D_n under Hertz)".to_string(), |e| format!("{e:.4}"));
                println!("  restitution {}–{}: {e} (median grains, m* = {:e} kg)", r.grain, r.partner, r.m_star);
            }
            Ok(())
        }
        Command::Accuracy { suite: AccuracySuite::Impact, out, .. } => {
            use shearlab::app::accuracy::{STEPS_PER_CONTACT, impact_suite, write_impact_suite};
            let rows = impact_suite(&STEPS_PER_CONTACT).map_err(anyhow::Error::msg)?;
            println!(
                "{:<22} {:>7} {:>9} {:>7} {:>11} {:>10} {:>10} {:>10}",
                "method", "N", "dt/limit", "steps", "wall [s]", "t_c err", "F err", "e err"
            );
            for r in &rows {
                println!(
                    "{:<22} {:>7} {:>9.3} {:>7} {:>11.3e} {:>10.2e} {:>10.2e} {:>10.2e}",
                    r.method.label(),
                    r.steps_per_contact,
                    r.dt_over_limit,
                    r.steps,
                    r.wall_seconds,
                    r.duration_error,
                    r.peak_force_error,
                    r.rebound_error
                );
                if let Some(why) = &r.failed {
                    println!("{:<22} {:>7} failed: {why}", "", "");
                }
            }
            let files = write_impact_suite(&out, &rows).with_context(|| format!("writing into {}", out.display()))?;
            println!("wrote {} into {}", files.join(", "), out.display());
            Ok(())
        }
        Command::Accuracy { suite: AccuracySuite::Limits, out, grains, .. } => {
            use shearlab::lab::limits::{HORIZON_STEPS, limits_suite};
            let rows = limits_suite(grains, HORIZON_STEPS).map_err(anyhow::Error::msg)?;
            println!(
                "{:<32} {:<18} {:>10} {:>5} {:>8} {:>8} {:>10} {:>8} {:>10} {:>8}  limit mode",
                "case", "scheme", "limit [s]", "z", "stable", "fails", "/undamped", "/set-up", "/running", "/modes"
            );
            for r in &rows {
                println!(
                    "{:<32} {:<18} {:>10.3e} {:>5.2} {:>8.3} {:>8.3} {:>10.3} {:>8.3} {:>10.3} {:>8.3}  {}",
                    r.case.label(),
                    r.scheme.label(),
                    r.estimates.limit,
                    r.estimates.contacts_per_grain,
                    r.stable_ratio,
                    r.failing_ratio,
                    r.failing_over_undamped(),
                    r.failing_over_setup(),
                    r.failing_over_running(),
                    r.failing_over_modes(),
                    r.estimates.mode
                );
                if let Some(why) = &r.failure {
                    println!("{:<32} guard: {why}", "");
                }
            }
            let files =
                shearlab::app::accuracy::write_limits_suite(&out, &rows).with_context(|| format!("writing into {}", out.display()))?;
            println!("wrote {} into {}", files.join(", "), out.display());
            Ok(())
        }
        Command::Accuracy { suite: AccuracySuite::Biaxial, out, scene, only, .. } => {
            use shearlab::app::accuracy_biaxial::{biaxial_suite, errors, noise_floor, protocols, write_biaxial_suite};
            let scene = shearlab::io::scene::Scene::load(&scene)?;
            let started = std::time::Instant::now();
            let mut chosen = protocols(scene.file.time_step.auto_safety());
            if !only.is_empty() {
                if let Some(bad) = only.iter().find(|l| !chosen.iter().any(|p| &p.label == *l)) {
                    let labels: Vec<&str> = chosen.iter().map(|p| p.label.as_str()).collect();
                    anyhow::bail!("--only: no protocol '{bad}' (the suite's are: {})", labels.join(", "));
                }
                chosen.retain(|p| only.contains(&p.label));
            }
            let suite = biaxial_suite(&scene, &chosen, |what| {
                eprintln!("[{:7.1} s] {what}", started.elapsed().as_secs_f64());
            })
            .map_err(anyhow::Error::msg)?;
            let p = &suite.prepared;
            println!("preparation: {} steps, {:.1} s; loading from t = {:.4e} s", p.steps, p.wall_seconds, p.state.time);
            println!(
                "{:<11} {:>9} {:>9} {:>8} {:>8} {:>7} {:>9} {:>9} {:>7} {:>7} {:>9} {:>7} {:>8} {:>8} {:>6}  failed",
                "protocol",
                "dt [s]",
                "I",
                "steps",
                "wall s",
                "row pk",
                "peak MPa",
                "4-6% MPa",
                "band°",
                "w d50",
                "residual",
                "dt/crit",
                "err pk",
                "err 5%",
                "Δ°"
            );
            let reference = suite.converged();
            for r in &suite.results {
                let e = reference.map(|c| errors(r, c));
                println!(
                    "{:<11} {:>9.3e} {:>9.2e} {:>8} {:>8.1} {:>7.4} {:>9.4} {:>9.4} {:>7.1} {:>7.1} {:>9.1e} {:>7.3} {:>8.4} {:>8.4} {:>6.1}  {}",
                    r.protocol.label,
                    r.dt,
                    r.inertial_number,
                    r.steps,
                    r.wall_seconds,
                    1e-6 * r.peak_stress,
                    r.smoothed_peak.map_or(f64::NAN, |p| 1e-6 * p.0),
                    r.stress_at_5_percent.map_or(f64::NAN, |s| 1e-6 * s),
                    r.band.as_ref().map_or(f64::NAN, |b| b.inclination_deg),
                    r.band.as_ref().and_then(|b| b.width_d50).unwrap_or(f64::NAN),
                    r.residual,
                    r.largest_dt_ratio,
                    e.map_or(f64::NAN, |e| e.peak_stress),
                    e.map_or(f64::NAN, |e| e.stress_at_5_percent),
                    e.map_or(f64::NAN, |e| e.inclination_deg),
                    r.failed.as_deref().or(r.band_error.as_deref()).unwrap_or("")
                );
            }
            if let Some((peak, mid)) = noise_floor(&suite) {
                println!("noise floor (relative sd over the step series, one inertial number): peak {peak:.4}, stress at 4-6 % {mid:.4}");
            }
            let files = write_biaxial_suite(&out, &suite).with_context(|| format!("writing into {}", out.display()))?;
            println!("wrote {} into {}", files.join(", "), out.display());
            Ok(())
        }
        Command::Accuracy { suite: AccuracySuite::Rapier, out, .. } => {
            use shearlab::app::accuracy_rapier::{rapier_suite, write_rapier_suite};
            let s = rapier_suite().map_err(anyhow::Error::msg)?;
            let h = shearlab::lab::impact::co_t1::analytic();
            println!("CO-T1 under rapier's impulse solver (Hertz: t_c = {:.3e} s, F_max = {:.4e} N)", h.duration, h.peak_force);
            println!(
                "{:>10} {:>5} {:>7} {:>11} {:>11} {:>8} {:>9} {:>9}",
                "dt [s]", "e", "steps", "t_c [s]", "F_max [N]", "rebound", "err t_c", "err F"
            );
            for r in &s.impacts {
                println!(
                    "{:>10.3e} {:>5} {:>7} {:>11.3e} {:>11.4e} {:>8.4} {:>9.2e} {:>9.2e}",
                    r.dt, r.restitution, r.contact_steps, r.duration, r.peak_force, r.rebound, r.duration_error, r.peak_force_error
                );
            }
            println!(
                "\nPile: supports' load / weight, kinetic / (weight r), force–overlap rank correlation, median and deepest overlap / r"
            );
            for p in &s.pile {
                println!(
                    "{:<24} dt {:.3e} s, {:>8} steps, {:>7.2} s wall: supports {:.4} (floor {:.4}), kinetic {:.2e}, {} contacts, correlation {:.3}, overlap {:.2e} / {:.2e}",
                    p.engine,
                    p.dt,
                    p.steps,
                    p.wall_seconds,
                    p.support_over_weight,
                    p.floor_over_weight,
                    p.kinetic_over_weight_radius,
                    p.contacts,
                    p.force_overlap_correlation,
                    p.median_overlap_over_radius,
                    p.max_overlap_over_radius
                );
            }
            let files = write_rapier_suite(&out, &s).with_context(|| format!("writing into {}", out.display()))?;
            println!("wrote {} into {}", files.join(", "), out.display());
            Ok(())
        }
        Command::Accuracy { suite: AccuracySuite::Skin, out, grains, .. } => {
            use shearlab::app::accuracy::{skin_suite, write_skin_suite};
            let rows = skin_suite(grains, 2000).map_err(anyhow::Error::msg)?;
            println!("{:>8} {:>9} {:>11} {:>13} {:>15}  same result", "skin/r0", "rebuilds", "candidates", "s per step", "neighbour s");
            for r in &rows {
                println!(
                    "{:>8} {:>9} {:>11} {:>13.3e} {:>15.3e}  {}",
                    r.skin_over_radius, r.rebuilds, r.candidates, r.seconds_per_step, r.neighbour_seconds_per_step, r.same_result
                );
            }
            let files = write_skin_suite(&out, &rows).with_context(|| format!("writing into {}", out.display()))?;
            println!("wrote {} into {}", files.join(", "), out.display());
            if rows.iter().any(|r| !r.same_result) {
                anyhow::bail!("a skin changed the result: see {}", out.join("accuracy_skin.csv").display());
            }
            Ok(())
        }
        Command::Import { what: ImportCommand::Lammps { atoms, pairs, scene, out } } => {
            let scene = scene.map(|s| shearlab::io::scene::Scene::load(&s)).transpose()?;
            let imported = shearlab::io::lammps_dump::import(&atoms, &pairs, scene.as_ref(), &out).map_err(anyhow::Error::msg)?;
            let with_contacts = imported.contacts.iter().filter(|c| c.is_some()).count();
            println!(
                "wrote {} states of {} grains into {}/states ({} with contacts{})",
                imported.states.len(),
                imported.atoms,
                out.display(),
                with_contacts,
                if imported.with_scene { "" } else { "; no --scene: placeholder materials, no walls" }
            );
            Ok(())
        }
        Command::Record { run_dir, scene, rrd, contacts_every, color_by } => {
            use shearlab::app::recording::{RecordingOptions, Sink};
            let scene = shearlab::io::scene::Scene::load(&scene)?;
            let options = RecordingOptions { sink: Sink::File(rrd.clone()), every: 1, contact_every: contacts_every, color_by };
            let frames = shearlab::app::recording::record_saved_states(&scene, &run_dir, options).map_err(anyhow::Error::msg)?;
            println!("recorded {frames} states of {} into {}", run_dir.display(), rrd.display());
            Ok(())
        }
        Command::Export { what: ExportCommand::Lammps { scene, out, state, steps, dump_every } } => {
            let scene_file = shearlab::io::scene::Scene::load(&scene)?;
            let state = state.map(|p| shearlab::io::run_files::read_state(&p)).transpose().map_err(anyhow::Error::msg)?;
            let export = shearlab::io::lammps_deck::export(&scene_file, state, &out, steps, dump_every).map_err(anyhow::Error::msg)?;
            println!("{}", export.describe());
            Ok(())
        }
        Command::Import { what: ImportCommand::LammpsData { file, out } } => {
            let data = shearlab::io::lammps_data::LammpsData::load(&file)?;
            let out = out.unwrap_or_else(|| file.with_extension("ron"));
            let written = shearlab::io::lammps_data::write_scene(&data, &out)?;
            println!("{}", written.describe());
            println!("wrote {} (run it: shearlab run {})", out.display(), out.display());
            Ok(())
        }
        Command::Bench { sizes, steps, threads, json, data, no_estimates } => {
            println!(
                "{:>8} {:>7} {:>7} {:>10} {:>16} {:>9} {:>9} {:>10}",
                "N", "threads", "steps", "wall [s]", "particle-steps/s", "contacts", "rebuilds", "bitwise=1T"
            );
            let mut all = vec![];
            // The walled packings of --sizes, or the data files instead.
            enum Workload {
                Walled(usize),
                Data(PathBuf),
            }
            let workloads: Vec<Workload> = if data.is_empty() {
                sizes.into_iter().map(Workload::Walled).collect()
            } else {
                data.into_iter().map(Workload::Data).collect()
            };
            for workload in workloads {
                let rows = match &workload {
                    Workload::Walled(n) => {
                        shearlab::app::bench::run(*n, steps, &threads, !no_estimates).with_context(|| format!("benchmark at N = {n}"))?
                    }
                    Workload::Data(file) => {
                        let st = shearlab::app::bench::data_state(&shearlab::io::lammps_data::LammpsData::load(file)?);
                        shearlab::app::bench::run_state(st, 1, steps, &threads, !no_estimates)
                            .with_context(|| format!("benchmark of {}", file.display()))?
                    }
                };
                for row in rows {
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
                    let per_step = row.wall_seconds / row.steps as f64;
                    if let (Some(bound), Some(modes)) = (row.bound_estimate_seconds, row.modes_estimate_seconds) {
                        eprintln!(
                            "         one running-limit estimate: bound {:.2e} s ({:.2} steps), fastest mode {:.2e} s ({:.1} steps; every 500 steps: {:.1} %)",
                            bound,
                            bound / per_step,
                            modes,
                            modes / per_step,
                            100.0 * modes / per_step / 500.0
                        );
                    }
                    all.push(row);
                }
            }
            if let Some(path) = json {
                shearlab::io::atomic::write_atomic(&path, serde_json::to_string_pretty(&all)?.as_bytes())?;
            }
            Ok(())
        }
    }
}

/// Lets SIGINT, SIGTERM and SIGHUP stop the run with a checkpoint ([`shearlab::app::runner::install_interrupt_handler`]).
fn interruptible(app: &mut bevy::app::App) -> Result<()> {
    let (flag, handled) = shearlab::app::runner::install_interrupt_handler();
    if handled.len() < 3 {
        eprintln!(
            "note: {} write a checkpoint; the other signals were ignored when shearlab started and stay ignored",
            if handled.is_empty() { "no signals".to_string() } else { handled.join(", ") }
        );
    }
    app.world_mut().resource_mut::<shearlab::app::runner::DemControl>().interrupt = Some(flag);
    Ok(())
}

/// Runs `app` to its end, prints the summary and fails if the run stopped early.
fn finish_run(app: bevy::app::App, out: &std::path::Path) -> Result<()> {
    let summary = shearlab::app::runner::run_to_end(app, out)?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    if let Some(e) = &summary.error {
        anyhow::bail!("the run stopped at step {}: {e} (outputs so far are in {})", summary.steps, out.display());
    }
    Ok(())
}

fn print_report(report: &StudyReport) {
    for n in &report.notes {
        println!("{n}");
    }
    for f in &report.files {
        println!("wrote {}", f.display());
    }
}
