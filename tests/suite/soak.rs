//! Soak (issue #16, item 7): a state the size of the largest shipped scene stepped a fixed
//! number of steps, its resident memory sampled at the start, its peak and the end, must stay
//! flat.
//!
//! The integration tests share one process, so the stepping runs in a child process of its
//! own: this test binary re-run on the `#[ignore]`d `soak_child` alone. By hand, the long form
//! (the closing note's figures):
//!
//! ```text
//! SHEARLAB_SOAK_STEPS=50000 cargo test --release --test suite soak::soak_child -- --ignored --exact --nocapture
//! ```

use std::path::Path;

/// Grains of the largest shipped scenes (the full biaxial ones, `count: 6720`, plus ~10 %
/// membrane nodes). Their preparation by inflation takes minutes, so the soak steps the
/// benchmark's random dense packing of the same size (`shearlab::app::bench::bench_state`:
/// Hertz–Mindlin grains in a walled box, the dense_box workload), whose per-step allocations
/// (neighbour lists, contact lists, the pair loop's scratch) are those of any scene.
const GRAINS: usize = 7400;

/// Steps of the CI form: ~4 s of stepping at 7 400 grains (release and CI's opt-level 3 for
/// this crate) after ~5 s of packing.
const CI_STEPS: u64 = 1500;

/// Steps before the start sample: the first neighbour-list build, the contact list's first
/// growth and the first step's scratch happen here, not in the soak.
const WARM_UP: u64 = 50;

/// Resident set size of this process, kB (`/proc/self/status`, VmRSS); `None` without /proc.
fn rss_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status.lines().find_map(|l| l.strip_prefix("VmRSS:")).and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

#[test]
#[ignore = "the child process of `soak_memory_stays_flat` (run alone, or by hand for the long form)"]
fn soak_child() {
    let steps: u64 = std::env::var("SHEARLAB_SOAK_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(CI_STEPS);
    let Some(_) = rss_kb() else {
        println!("SOAK skipped: no /proc/self/status");
        return;
    };
    let mut st = shearlab::app::bench::bench_state(GRAINS, 1);
    // Shaken: random velocities up to 0.5 m/s per component move the grains across the skin
    // within tens of steps, so the soak goes through neighbour-list rebuilds and contacts made
    // and lost (the packing at rest rebuilds once in 1 500 steps).
    let mut rng = shearlab::dem::rng::Rng::new(7);
    for v in &mut st.particles.velocity {
        *v = nalgebra::Vector3::new(rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), rng.range(-0.5, 0.5));
    }
    let mut sim = shearlab::dem::Simulation::new(st, 1).unwrap();
    sim.run_steps(WARM_UP).unwrap();
    let start = rss_kb().unwrap();
    let (contacts_start, rebuilds_start) = (sim.state.pairs.len(), sim.stats().rebuilds);
    let mut peak = start;
    let mut max_contacts = contacts_start;
    // 100 samples over the run (each printed with SHEARLAB_SOAK_TRACE=1).
    let trace = std::env::var_os("SHEARLAB_SOAK_TRACE").is_some();
    let every = (steps / 100).max(1);
    let mut done = 0;
    let mut mid = None;
    while done < steps {
        let n = every.min(steps - done);
        sim.run_steps(n).unwrap();
        done += n;
        let now = rss_kb().unwrap();
        peak = peak.max(now);
        if mid.is_none() && done >= steps / 2 {
            mid = Some(now);
        }
        if trace {
            println!("step {} rss_kb {now} contacts {} rebuilds {}", sim.state.step, sim.state.pairs.len(), sim.stats().rebuilds);
        }
        max_contacts = max_contacts.max(sim.state.pairs.len());
    }
    let end = rss_kb().unwrap();
    println!(
        "SOAK grains={GRAINS} steps={steps} start_kb={start} mid_kb={} peak_kb={peak} end_kb={end} contacts_start={contacts_start} contacts_max={max_contacts} pair_bytes={} rebuilds={}",
        mid.unwrap(),
        std::mem::size_of::<shearlab::dem::contact::PairContact>(),
        sim.stats().rebuilds - rebuilds_start
    );
}

/// `key=value` of the child's report line.
fn field(line: &str, key: &str) -> u64 {
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(&format!("{key}=")))
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no {key} in {line}"))
}

#[test]
fn soak_memory_stays_flat() {
    let exe = std::env::current_exe().unwrap();
    let out = std::process::Command::new(&exe)
        .args(["soak::soak_child", "--exact", "--ignored", "--nocapture", "--test-threads=1"])
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "the soak child failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    // libtest prints `test soak::soak_child ... ` before the child's own output.
    let line = stdout.lines().find_map(|l| l.find("SOAK ").map(|at| &l[at..])).unwrap_or_else(|| panic!("no SOAK line in\n{stdout}"));
    eprintln!("{line}");
    if line.starts_with("SOAK skipped") {
        return;
    }
    let (start, peak, end) = (field(line, "start_kb"), field(line, "peak_kb"), field(line, "end_kb"));
    assert!(field(line, "rebuilds") >= 5, "the soak must go through neighbour-list rebuilds: {line}");
    // The bound. The step's largest buffers are the contact list and the neighbour candidates
    // (about as many entries), rebuilt at every neighbour-list rebuild: a new list is built
    // while the old one lives, and glibc keeps the freed blocks in its heap (its mmap threshold
    // rises after the first large free). Measured: resident memory steps up by one list's
    // size (4 MB here, 25 400 contacts × 160 B) at two early rebuilds, then stays flat to the
    // end (SHEARLAB_SOAK_TRACE=1; 12 000 steps: start 27.0 MB, peak and end 31.2 MB). So:
    // - start to peak: at most 2 copies of each of the two lists at their largest, + 4 MiB of
    //   allocator arenas and page granularity;
    // - the second half (mid to end) flat within one list's size: after ~15 rebuilds the
    //   allocator has what it needs.
    // What it catches: growth per step or per rebuild that scales with the state (a per-step
    // buffer of one f64 per grain kept, 59 kB × 1 500 steps = 88 MB; a list appended to at
    // each rebuild instead of cleared, 4 MB × 15). What it cannot: a leak below ~4 MB over
    // the second half (under ~5 kB a step), which the by-hand form over 50 000 steps shows.
    let list_kb = field(line, "contacts_max") * field(line, "pair_bytes") / 1024;
    let bound_kb = 2 * 2 * list_kb + 4096;
    assert!(peak - start <= bound_kb, "resident memory grew from {start} kB to a peak of {peak} kB (bound +{bound_kb} kB): {line}");
    let mid = field(line, "mid_kb");
    assert!(end <= mid + list_kb, "resident memory still grows in the second half: {mid} kB to {end} kB (bound +{list_kb} kB): {line}");
}
