//! End-to-end test of the viewer: the real binary in a virtual X server.
//!
//! Starts `Xvfb`, runs `raypack view` on the default scene with Vulkan through
//! Mesa's lavapipe (a CPU driver, so no GPU is needed), and checks, from the
//! log and the screenshot, that it
//! 1. presents frames and exits after `--frames N`, writing a non-blank screenshot;
//!    the embedded `swarm` plays its animation from `--time`, posing the world;
//! 2. switches traversal modes and debug views on key presses (sent with xdotool);
//! 3. runs the quick error sweep of the view (G) in the background to its report;
//! 4. rejects bad drops (an empty file, several files at once, a broken glTF)
//!    with a message and keeps running;
//! 5. loads a scene dropped through the XDND protocol (tests/support/xdnd_drop.py,
//!    a python3-xlib drag source) and retitles the window;
//! 6. quits on Escape, writing the screenshot.
//!
//! Needs: xvfb mesa-vulkan-drivers libvulkan1 xdotool python3-xlib (see .ci/run).
//! Fails when Xvfb cannot be started, unless `RAYPACK_ALLOW_SKIP=1`.

mod resources;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const WIDTH: &str = "640";
const HEIGHT: &str = "360";

/// A virtual X server, stopped on drop.
struct Xvfb {
    child: Child,
    display: String,
}

impl Drop for Xvfb {
    /// SIGTERM first, so the server removes its `/tmp/.X<n>-lock` and socket
    /// (a SIGKILLed server leaves them behind, and a machine that runs the
    /// suite often fills up with stale locks); SIGKILL if it lingers.
    fn drop(&mut self) {
        let _ = Command::new("kill").args(["-TERM", &self.child.id().to_string()]).status();
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts Xvfb on a display it picks itself (`-displayfd`: the server skips
/// displays in use, clears stale locks of dead servers, and writes the number
/// it took once it accepts connections); `Err` says why it could not.
fn start_xvfb() -> Result<Xvfb, String> {
    let spawned = Command::new("Xvfb")
        .args(["-displayfd", "1", "-screen", "0", "1280x800x24", "-nolisten", "tcp"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn();
    let mut child = match spawned {
        Ok(c) => c,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err("the Xvfb binary is not installed (apt-get install xvfb)".into())
        }
        Err(e) => return Err(format!("cannot run Xvfb: {e}")),
    };
    let (tx, rx) = std::sync::mpsc::channel();
    let stdout = child.stdout.take().expect("piped stdout");
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let stderr = child.stderr.take().expect("piped stderr");
    let errors = Arc::new(Mutex::new(String::new()));
    let sink = Arc::clone(&errors);
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let mut text = sink.lock().unwrap();
            text.push_str(&line);
            text.push('\n');
        }
    });
    let why = match rx.recv_timeout(Duration::from_secs(20)) {
        Ok(line) => match line.trim().parse::<u32>() {
            Ok(n) => return Ok(Xvfb { child, display: format!(":{n}") }),
            Err(_) => format!("Xvfb printed no display number ({:?})", line.trim()),
        },
        Err(_) => "Xvfb did not come up within 20 s".to_string(),
    };
    let _ = child.kill();
    let _ = child.wait();
    std::thread::sleep(Duration::from_millis(100));
    Err(format!("{why}; its stderr: {}", errors.lock().unwrap().trim()))
}

/// A running viewer whose log (stderr and stdout) is collected line by line.
struct Viewer {
    child: Child,
    log: Arc<Mutex<Vec<String>>>,
}

impl Viewer {
    fn start(display: &str, args: &[&str]) -> Viewer {
        let mut child = Command::new(env!("CARGO_BIN_EXE_raypack"))
            .args(args)
            .env("DISPLAY", display)
            .env_remove("WAYLAND_DISPLAY")
            .env("RUST_LOG", "raypack=info")
            .env("WGPU_BACKEND", "vulkan")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("cannot start the raypack binary");
        let log = Arc::new(Mutex::new(Vec::new()));
        for stream in [
            Box::new(child.stderr.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stdout.take().unwrap()),
        ] {
            let log = log.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stream).lines().map_while(Result::ok) {
                    eprintln!("  | {line}");
                    log.lock().unwrap().push(line);
                }
            });
        }
        Viewer { child, log }
    }

    fn log_text(&self) -> String {
        self.log.lock().unwrap().join("\n")
    }

    fn has(&self, needle: &str) -> bool {
        self.log.lock().unwrap().iter().any(|l| l.contains(needle))
    }

    /// Waits until a log line contains `needle`; panics (with the log) on timeout or exit.
    fn wait_for(&mut self, needle: &str, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        loop {
            if self.has(needle) {
                return;
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                std::thread::sleep(Duration::from_millis(200)); // let the readers drain
                if self.has(needle) {
                    return;
                }
                panic!("raypack exited ({status}) before logging {needle:?}; log:\n{}", self.log_text());
            }
            if Instant::now() > deadline {
                panic!("no {needle:?} in the log within {timeout:?}; log:\n{}", self.log_text());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                std::thread::sleep(Duration::from_millis(200));
                return status;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("raypack did not exit within {timeout:?}; log:\n{}", self.log_text());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Viewer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn xdotool(display: &str, args: &[&str]) -> String {
    let out = Command::new("xdotool")
        .args(args)
        .env("DISPLAY", display)
        .output()
        .expect("cannot run xdotool (apt-get install xdotool)");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The id of the viewer window whose title matches `title` (a regex), waiting for it.
fn find_window(display: &str, title: &str) -> String {
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        if let Some(id) = xdotool(display, &["search", "--name", title]).lines().next() {
            return id.trim().to_string();
        }
        assert!(Instant::now() < deadline, "no window titled {title:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn key(display: &str, window: &str, keys: &[&str]) {
    xdotool(display, &["windowfocus", window]);
    std::thread::sleep(Duration::from_millis(100));
    let mut args = vec!["key", "--delay", "80"];
    args.extend_from_slice(keys);
    xdotool(display, &args);
}

/// A Python 3 that has python3-xlib (apt installs it for /usr/bin/python3).
fn python_with_xlib() -> String {
    for python in ["/usr/bin/python3", "python3"] {
        let ok = Command::new(python).args(["-c", "import Xlib"]).output().is_ok_and(|o| o.status.success());
        if ok {
            return python.to_string();
        }
    }
    panic!("no python3 with the Xlib module (apt-get install python3-xlib)");
}

/// Drops `files` on `window` through XDND; returns the script's exit code.
fn drop_files(display: &str, window: &str, files: &[&Path]) -> i32 {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/support/xdnd_drop.py");
    let status = Command::new(python_with_xlib())
        .arg(script)
        .arg(window)
        .args(files)
        .env("DISPLAY", display)
        .status()
        .expect("cannot run the XDND script");
    status.code().unwrap_or(-1)
}

/// Fails unless the PNG at `path` shows a picture (not one flat colour, not black).
fn assert_not_blank(path: &Path) {
    let img = image::open(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display())).to_rgb8();
    assert!(img.width() > 0 && img.height() > 0);
    let mut colors = std::collections::HashSet::new();
    let (mut sum, mut sum_sq, mut lit) = (0f64, 0f64, 0usize);
    for p in img.pixels() {
        colors.insert([p[0] >> 3, p[1] >> 3, p[2] >> 3]);
        let y = 0.2126 * p[0] as f64 + 0.7152 * p[1] as f64 + 0.0722 * p[2] as f64;
        sum += y;
        sum_sq += y * y;
        lit += usize::from(y > 16.0);
    }
    let n = (img.width() * img.height()) as f64;
    let std_dev = (sum_sq / n - (sum / n).powi(2)).max(0.0).sqrt();
    assert!(colors.len() > 32, "{}: only {} colours", path.display(), colors.len());
    assert!(std_dev > 10.0, "{}: luminance std dev {std_dev:.1}", path.display());
    assert!(lit as f64 > 0.2 * n, "{}: mostly black", path.display());
}

/// Needs a display: starts Xvfb (a failure to start fails the test;
/// `RAYPACK_ALLOW_SKIP=1` skips it).
#[test]
fn viewer_end_to_end() {
    let xvfb = match start_xvfb() {
        Ok(x) => x,
        Err(why) => {
            let how = "install xvfb mesa-vulkan-drivers libvulkan1 xdotool python3-xlib libxkbcommon-x11-0 \
                       x11-utils (what .ci/run installs)";
            return resources::missing(&format!("needs a virtual display, and Xvfb cannot start: {why}"), how)
                .unwrap_or(());
        }
    };
    let display = xvfb.display.clone();
    let started = Instant::now();
    let dir = std::env::temp_dir().join(format!("raypack-viewer-e2e-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();

    // 1. --frames N exits by itself and writes a screenshot.
    let shot = dir.join("frames.png");
    let mut v = Viewer::start(
        &display,
        &["view", "--frames", "3", "--width", WIDTH, "--height", HEIGHT, "--screenshot", shot.to_str().unwrap()],
    );
    let status = v.wait_exit(Duration::from_secs(90));
    assert!(status.success(), "raypack view --frames 3 failed ({status}); log:\n{}", v.log_text());
    assert!(v.has("first frame presented"), "{}", v.log_text());
    assert!(v.has("exiting after 3 presented frames"), "{}", v.log_text());
    assert!(v.has("screenshot written"), "{}", v.log_text());
    assert_not_blank(&shot);
    drop(v);

    // 1b. The embedded swarm plays its animation from --time: the world is
    // posed (the TLAS rebuilt) between frames.
    let shot = dir.join("swarm.png");
    let mut v = Viewer::start(
        &display,
        &[
            "view",
            "swarm",
            "--time",
            "2",
            "--frames",
            "4",
            "--width",
            "320",
            "--height",
            "180",
            "--screenshot",
            shot.to_str().unwrap(),
        ],
    );
    let status = v.wait_exit(Duration::from_secs(120));
    assert!(status.success(), "raypack view swarm failed ({status}); log:\n{}", v.log_text());
    assert!(v.has("swarm ready"), "{}", v.log_text());
    assert!(v.has("playing animation \"orbits\" (20.00 s) from 2.00 s"), "{}", v.log_text());
    assert!(v.has("first pose of swarm at 2.00 s: 4000 instances moved"), "{}", v.log_text());
    assert_not_blank(&shot);
    drop(v);

    // 2.-6. An interactive session, ended with Escape.
    let shot = dir.join("session.png");
    let mut v = Viewer::start(
        &display,
        &["view", "--frames", "1000000", "--width", WIDTH, "--height", HEIGHT, "--screenshot", shot.to_str().unwrap()],
    );
    v.wait_for("first frame presented", Duration::from_secs(90));
    let window = find_window(&display, "^raypack - default scene$");

    // Traversal modes per ray kind (M, N, B) and every debug view (V, wrapping back to shaded).
    key(&display, &window, &["m", "n", "b"]);
    v.wait_for("primary mode -> ", Duration::from_secs(10));
    v.wait_for("shadow mode -> ", Duration::from_secs(10));
    v.wait_for("reflection mode -> ", Duration::from_secs(10));
    // One press at a time: the log describes the net change of an event-loop
    // turn, and a busy machine can deliver two presses in one turn.
    let views = raypack::render::DebugView::ALL;
    for view in views.iter().skip(1).chain([&views[0]]) {
        key(&display, &window, &["v"]);
        v.wait_for(&format!("debug view -> {}", view.name()), Duration::from_secs(10));
    }

    // Adaptive resolution (on by default): holding W flies, and the frame
    // log shows frames traced below full scale; once the view is still it
    // shows full scale again.
    let scale_of = |line: &str| -> Option<f32> {
        let rest = line.split("; scale ").nth(1)?;
        rest.split(|c: char| !(c.is_ascii_digit() || c == '.')).next()?.parse().ok()
    };
    let frame_lines = |v: &Viewer, from: usize| -> Vec<f32> {
        v.log.lock().unwrap()[from..].iter().filter(|l| l.contains("presented ")).filter_map(|l| scale_of(l)).collect()
    };
    xdotool(&display, &["windowfocus", &window]);
    std::thread::sleep(Duration::from_millis(100));
    let from = v.log.lock().unwrap().len();
    xdotool(&display, &["keydown", "w"]);
    let deadline = Instant::now() + Duration::from_secs(30);
    while !frame_lines(&v, from).iter().any(|&s| s < 0.99) {
        assert!(Instant::now() < deadline, "no reduced scale while moving:\n{}", v.log_text());
        std::thread::sleep(Duration::from_millis(100));
    }
    xdotool(&display, &["keyup", "w"]);
    let from = v.log.lock().unwrap().len();
    let deadline = Instant::now() + Duration::from_secs(30);
    while !frame_lines(&v, from).iter().any(|&s| s >= 0.99) {
        assert!(Instant::now() < deadline, "no full scale once still:\n{}", v.log_text());
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(v.has("input latency "), "{}", v.log_text());

    // The camera as options (P): logged for `raypack render`.
    key(&display, &window, &["p"]);
    v.wait_for("camera: --eye ", Duration::from_secs(10));

    // A quick error sweep of the view (G) runs in the background and
    // writes its report (which the Error report window then shows).
    key(&display, &window, &["g"]);
    v.wait_for("quick sweep of the view: ", Duration::from_secs(10));
    v.wait_for("quick sweep done: ", Duration::from_secs(240));
    let done = v.log.lock().unwrap().iter().find(|l| l.contains("quick sweep done: ")).cloned().unwrap();
    let report_dir = PathBuf::from(done.split(", written to ").nth(1).expect("the report's directory").trim());
    for file in ["report.json", "pareto.png", "pareto.svg"] {
        assert!(report_dir.join(file).is_file(), "no {file} in {}:\n{}", report_dir.display(), v.log_text());
    }
    let _ = std::fs::remove_dir_all(&report_dir);

    // Bad drops: each is refused with a message, and the viewer carries on.
    let empty = dir.join("empty.glb");
    std::fs::write(&empty, b"").unwrap();
    let broken = dir.join("broken.glb");
    std::fs::write(&broken, b"glTF\x02\x00\x00\x00 definitely not a valid binary glTF").unwrap();
    let boxed = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes/Box/glTF-Binary/Box.glb");
    assert!(boxed.exists(), "{} is missing", boxed.display());

    assert_eq!(drop_files(&display, &window, &[&empty]), 0);
    v.wait_for("empty.glb is empty (0 bytes)", Duration::from_secs(10));
    assert_eq!(drop_files(&display, &window, &[&boxed, &empty]), 0);
    v.wait_for("2 files were dropped at once", Duration::from_secs(10));
    assert_eq!(drop_files(&display, &window, &[&broken]), 0);
    v.wait_for("failed to load", Duration::from_secs(30));
    assert!(!v.has("loaded scene"), "a bad drop replaced the scene:\n{}", v.log_text());

    // A good drop: the scene loads in the background and replaces the default one.
    assert_eq!(drop_files(&display, &window, &[&boxed]), 0);
    v.wait_for("loaded scene Box.glb", Duration::from_secs(30));
    find_window(&display, "^raypack - Box.glb$");
    // Frames keep coming after the swap (the periodic frame log line).
    let lines_before = v.log.lock().unwrap().len();
    let deadline = Instant::now() + Duration::from_secs(20);
    while !v.log.lock().unwrap()[lines_before..].iter().any(|l| l.contains("presented ")) {
        assert!(Instant::now() < deadline, "no frames after loading Box.glb:\n{}", v.log_text());
        std::thread::sleep(Duration::from_millis(100));
    }

    key(&display, &window, &["Escape"]);
    let status = v.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "raypack exited with {status}; log:\n{}", v.log_text());
    assert!(v.has("screenshot written"), "{}", v.log_text());
    assert!(!v.has("panicked"), "{}", v.log_text());
    assert_not_blank(&shot);

    let _ = std::fs::remove_dir_all(&dir);
    eprintln!("viewer e2e took {:.1} s", started.elapsed().as_secs_f64());
}
