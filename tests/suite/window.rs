//! The lab window, started as a person would start it: the real `shearlab lab` binary under
//! Xvfb with Mesa's software Vulkan driver (lavapipe), on the reduced biaxial scene. Its
//! self-test plays 30 frames, pauses, clicks the grain at the specimen's centre on screen with
//! a synthetic mouse event, saves a screenshot and a report (`src/app/window/selftest.rs`).
//!
//! From the report: the physics stepped in the window, every particle has an entity, the
//! clicked grain's REV was built with finite tensors, and the record button wrote a complete
//! recording. From the pixels: the grains are drawn
//! in the colour map's colours, the colour bar steps through the bins in order, and the egui
//! panels are there.
//!
//! What it leaves out (the cheapest form that still runs the real app, CI has 2 cores):
//! the frame rate (README, measured in release), drags and the wheel, the scene picker, the
//! replay and the edits through the panels (their logic is unit-tested without a window).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use shearlab::app::window::fields::{COLOUR_BINS, bin_colour};

fn xvfb_run() -> PathBuf {
    let found = std::env::var_os("PATH").and_then(|p| std::env::split_paths(&p).map(|d| d.join("xvfb-run")).find(|p| p.is_file()));
    found.expect("xvfb-run not found: the window test needs Debian's xvfb and mesa-vulkan-drivers (.ci/run installs them)")
}

struct Shot {
    w: usize,
    h: usize,
    rgb: Vec<u8>,
}

impl Shot {
    fn read(path: &Path) -> Shot {
        let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).expect("the screenshot exists")));
        let mut reader = decoder.read_info().expect("a PNG");
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).expect("one frame");
        assert_eq!(info.color_type, png::ColorType::Rgb, "the lab writes RGB screenshots");
        buf.truncate(info.buffer_size());
        Shot { w: info.width as usize, h: info.height as usize, rgb: buf }
    }

    fn px(&self, x: usize, y: usize) -> [u8; 3] {
        let k = 3 * (y * self.w + x);
        [self.rgb[k], self.rgb[k + 1], self.rgb[k + 2]]
    }
}

/// The bin whose colour `c` is (each channel within 2: egui draws the bar's rects exactly, the
/// last bit is sRGB rounding).
fn bin_of(c: [u8; 3]) -> Option<usize> {
    (0..COLOUR_BINS).find(|&k| {
        let b = bin_colour(k);
        (0..3).all(|i| (c[i] as i32 - b[i] as i32).abs() <= 2)
    })
}

#[test]
fn the_lab_plays_a_scene_and_inspects_the_grain_a_click_hits() {
    let xvfb = xvfb_run();
    let dir = std::env::temp_dir().join(format!("shearlab_window_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a temp dir");
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/biaxial_unbonded_small.ron");
    let mut child = Command::new(xvfb)
        .args(["-a", "-s", "-screen 0 1280x800x24"])
        .arg(env!("CARGO_BIN_EXE_shearlab"))
        .arg("lab")
        .arg(&scene)
        .arg("--out")
        .arg(dir.join("out"))
        .arg("--self-test")
        .arg(&dir)
        // Mesa's software rasteriser: the same pixels on any machine without a GPU.
        .env("WGPU_BACKEND", "vulkan")
        .env("VK_ICD_FILENAMES", "/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("xvfb-run starts");
    // The self-test exits by itself; 15 minutes bounds a hang (the debug build on 2 cores
    // takes ~1–3 minutes).
    let started = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("waitable") {
            break s;
        }
        if started.elapsed() > Duration::from_secs(900) {
            let _ = child.kill();
            panic!("the lab's self-test did not finish in 15 minutes");
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let out = child.wait_with_output().expect("output");
    let log = format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(status.success(), "the lab exited with {status}:\n{log}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("selftest.json")).expect("the report")).expect("JSON");
    let num = |k: &str| report[k].as_f64().unwrap_or_else(|| panic!("{k} in {report}"));
    assert!(num("steps") > 0.0, "the physics stepped in the window: {report}");
    assert_eq!(num("grain_entities"), num("particles"), "one entity per particle");
    assert!(report["inspected_grain"].is_u64(), "the click selected a grain: {report}");
    assert!(report["inspector_error"].is_null(), "its REV was built: {report}");
    assert!(num("inspector_members") >= 4.0, "a REV has at least 4 grains: {report}");
    assert_eq!(report["tensors_finite"], true, "{report}");
    // Reset rebuilds the scene on a worker thread: frames go on being drawn meanwhile, and the
    // new run starts at step 0 with the same particles.
    assert!(num("reset_frames_while_building") >= 1.0, "the window froze during the rebuild: {report}");
    assert_eq!(num("reset_step"), 0.0, "{report}");
    assert_eq!(num("reset_particles"), num("particles"), "{report}");
    // The record button, on for the played frames: a complete recording of the lab's run.
    let rrd = report["recording"].as_str().unwrap_or_else(|| panic!("no recording: {report}"));
    let rec = shearlab::app::recording::read_recording(Path::new(rrd)).unwrap_or_else(|e| panic!("{e}"));
    assert!(!rec.entities[shearlab::app::recording::GRAINS].instances.is_empty(), "no frame recorded");
    assert!(rec.entities.contains_key(&format!("{}/axial_stress", shearlab::app::recording::EXPERIMENT)));
    assert!(rec.entities.contains_key(shearlab::app::recording::MEMBRANE));

    let shot = Shot::read(&dir.join("lab.png"));
    assert_eq!((shot.w, shot.h), (1280, 800), "the window's size");
    // Panels: the left one (300 px) is egui's dark neutral fill behind its text and widgets.
    let (mut neutral, mut all) = (0, 0);
    for y in (0..shot.h - 220).step_by(3) {
        for x in (4..296).step_by(3) {
            let c = shot.px(x, y);
            let (lo, hi) = (*c.iter().min().expect("3"), *c.iter().max().expect("3"));
            neutral += usize::from(hi - lo <= 4 && hi < 70);
            all += 1;
        }
    }
    assert!(neutral * 2 > all, "the left panel's fill covers {neutral} of {all} samples");
    // The colour bar: one row where ≥ 3/4 of the bins appear left to right, in order.
    let bar = (0..shot.h).find(|&y| {
        let mut last = None;
        let mut steps = 0;
        for x in 0..300 {
            if let Some(k) = bin_of(shot.px(x, y)) {
                if last.is_some_and(|l| k == l + 1) {
                    steps += 1;
                }
                if last.is_none_or(|l| k >= l) {
                    last = Some(k);
                }
            }
        }
        steps >= COLOUR_BINS * 3 / 4
    });
    assert!(bar.is_some(), "no colour bar in the left panel");
    // Grains: the viewport between the panels is mostly shaded viridis (saturated), not the
    // neutral background.
    let (mut coloured, mut all) = (0, 0);
    for y in (0..shot.h - 220).step_by(2) {
        for x in (310..930).step_by(2) {
            let c = shot.px(x, y);
            let (lo, hi) = (*c.iter().min().expect("3"), *c.iter().max().expect("3"));
            coloured += usize::from(hi - lo > 30);
            all += 1;
        }
    }
    assert!(coloured * 20 > all, "grains cover {coloured} of {all} viewport samples");
    let _ = std::fs::remove_dir_all(&dir);
}
