//! Kills, Ctrl-C and faults lose nothing: a run killed at any moment and resumed from its
//! checkpoint writes the same bytes as one that never stopped; a full disk or an
//! unwritable folder is one clear line, and the frames before it stay whole.
//!
//! Every output file is compared byte for byte, except the wall-clock fields `ms` and
//! `ms_per_substep` of `stats.jsonl`, which are removed from each line before comparing.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_powder");

/// 16^3 cells, a ball of about 4k grains thrown at a wall in a wind: grains split into
/// dust, smog comes off and condenses again, so the smog state carries over frames.
const SCENE: &str = r#"
seed = 3
[domain]
resolution = [16, 16, 16]
cell_size = 0.02
[time]
frames = 24
[solver]
# Loose, so that the pressure solves' warm starts show in the frames.
pressure_tolerance = 1e-4
[transition]
u_max = 2.5
u_rel = 0.3
[[body]]
kind = "grain"
shape = { type = "sphere", center = [0.14, 0.18, 0.16], radius = 0.1 }
velocity = [2.0, 0.8, 0.0]
[[wind]]
type = "uniform"
velocity = [0.0, 0.0, 0.5]
start = 0.0
end = 10.0
"#;
const FRAMES: u32 = 24;

fn root() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("powder-resume");
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("scene.toml"), SCENE).unwrap();
        dir
    })
}

fn fresh(name: &str) -> PathBuf {
    let dir = root().join(name);
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// `powder run scene.toml --out OUT --quiet --threads 2 ARGS`.
fn powder(out: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(BIN);
    c.arg("run")
        .arg(root().join("scene.toml"))
        .arg("--out")
        .arg(out)
        .args(["--quiet", "--threads", "2"])
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn run_ok(out: &Path, args: &[&str]) {
    let o = powder(out, args).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
}

/// The uninterrupted run, made once.
fn reference() -> &'static Path {
    static A: OnceLock<PathBuf> = OnceLock::new();
    A.get_or_init(|| {
        let a = fresh("uninterrupted");
        run_ok(&a, &[]);
        let stats = std::fs::read_to_string(a.join("stats.jsonl")).unwrap();
        let smog = stats
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .filter(|v| v["mass"]["smog"].as_f64().unwrap() > 0.0)
            .count();
        assert!(smog >= 10, "the scene must keep smog in most frames");
        a
    })
}

/// Every file under `dir`, relative to it, sorted.
fn files(dir: &Path) -> Vec<PathBuf> {
    fn walk(base: &Path, dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                out.push(p.strip_prefix(base).unwrap().to_owned());
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

/// A stats line without its wall-clock timings.
fn without_timings(line: &str) -> String {
    let mut v: serde_json::Value = serde_json::from_str(line).unwrap();
    let o = v.as_object_mut().unwrap();
    assert!(o.remove("ms").is_some() && o.remove("ms_per_substep").is_some());
    v.to_string()
}

/// `b` holds the same files as `a`, byte for byte (stats without timings).
fn assert_same_outputs(a: &Path, b: &Path) {
    let names = files(a);
    assert_eq!(names, files(b), "different sets of files");
    assert!(
        names.len() > 3 * FRAMES as usize,
        "too few files: {names:?}"
    );
    // The checkpoint last: a difference in a frame says more.
    let (mut names, last): (Vec<_>, Vec<_>) = names
        .into_iter()
        .partition(|n| n != Path::new("checkpoint.bin"));
    names.extend(last);
    for name in names {
        let (x, y) = (a.join(&name), b.join(&name));
        if name == Path::new("stats.jsonl") {
            let (x, y) = (
                std::fs::read_to_string(x).unwrap(),
                std::fs::read_to_string(y).unwrap(),
            );
            assert_eq!(x.lines().count(), FRAMES as usize);
            let x: Vec<_> = x.lines().map(without_timings).collect();
            let y: Vec<_> = y.lines().map(without_timings).collect();
            assert!(x == y, "stats.jsonl differs");
        } else {
            assert!(
                std::fs::read(x).unwrap() == std::fs::read(y).unwrap(),
                "{} differs",
                name.display()
            );
        }
    }
}

/// Particle frames on disk.
fn frames_on_disk(out: &Path) -> u32 {
    std::fs::read_dir(out.join("particles"))
        .map(|d| d.count() as u32)
        .unwrap_or(0)
}

fn checkpoint_frame(out: &Path) -> u32 {
    let bytes = std::fs::read(out.join("checkpoint.bin")).unwrap();
    powder::checkpoint::read_header(&bytes).unwrap().frame
}

/// xorshift64*: the kill moments come from a fixed seed.
struct Rng(u64);
impl Rng {
    fn below(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) % n
    }
}

/// Waits until `frame`'s PLY appears or the child ends; true if it is still running.
fn wait_for_frame(child: &mut Child, out: &Path, frame: u32) -> bool {
    let ply = out.join(format!("particles/{frame:04}.ply"));
    let deadline = Instant::now() + Duration::from_secs(120);
    while !ply.exists() {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        assert!(Instant::now() < deadline, "frame {frame} never came");
        std::thread::sleep(Duration::from_millis(1));
    }
    child.try_wait().unwrap().is_none()
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, sig) }, 0);
}

/// Substeps that fail (`POWDER_FAIL_SUBSTEPS`, one of them twice) roll back from the
/// checkpoint of the frame before (every frame has one, the start too) to the bits of the
/// copy in memory that a run without those checkpoints keeps; and the failures did
/// happen: their retried, shorter substeps change frame 1 on.
#[test]
fn failed_substeps_roll_back_from_the_checkpoint_as_from_memory() {
    let failing = |name, args: &[&str]| {
        let d = fresh(name);
        let o = powder(&d, args)
            .env("POWDER_FAIL_SUBSTEPS", "3,3,11,30")
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
        d
    };
    let disk = failing("fail-disk", &[]);
    let memory = failing("fail-memory", &["--checkpoint-every", "1000"]);
    assert_same_outputs(&memory, &disk);
    let first = |d: &Path| std::fs::read(d.join("particles/0001.ply")).unwrap();
    assert!(
        first(reference()) != first(&disk),
        "the failures changed nothing"
    );

    // A substep that fails every retry fails the first frame; the start's checkpoint
    // stays, and the run resumes from it to the uninterrupted run's files.
    let d = fresh("fail-first");
    let o = powder(&d, &[])
        .env("POWDER_FAIL_SUBSTEPS", "2,2,2,2,2")
        .output()
        .unwrap();
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("frame 1 failed")
            && err.contains("no frame is complete")
            && err.contains("--resume continues from frame 0"),
        "{err}"
    );
    assert_eq!(checkpoint_frame(&d), 0);
    run_ok(&d, &["--resume"]);
    assert_same_outputs(reference(), &d);
}

#[test]
fn killed_runs_resume_to_identical_files() {
    let a = reference();
    let b = fresh("killed");
    let mut rng = Rng(0x5EED_0FC0_FFEE);
    let mut kills = 0;
    let mut resumed = false;
    // The first try is killed a seeded 0-80 ms after it starts (perhaps before its first
    // checkpoint); later ones once a frame 3-4 past the last checkpoint has appeared, then
    // after a seeded share of the frame before it took: mid-step, mid-write or
    // mid-checkpoint of the next frame, however fast frames are. (A fixed 0-40 ms let the
    // run finish first once frames took 10 ms.)
    for t in 0..6 {
        let done = if resumed { checkpoint_frame(&b) } else { 0 };
        // Two frames short of the end at least, so that the kill lands before the run ends:
        // a frame appears while the next one is computed. The frame before the target is
        // past the last checkpoint by two, so no killed try left it on disk.
        if done + 3 > FRAMES - 2 {
            break;
        }
        let target = done + 3 + rng.below(2.min(FRAMES - done - 4) as u64) as u32;
        let share = rng.below(1000) as f64 / 1000.0;
        let mut cmd = powder(&b, if resumed { &["--resume"] } else { &[] });
        let mut child = cmd.spawn().unwrap();
        let wait = if t == 0 {
            Some(Duration::from_millis(rng.below(80)))
        } else if wait_for_frame(&mut child, &b, target - 1) {
            let before = Instant::now();
            wait_for_frame(&mut child, &b, target).then(|| before.elapsed().mul_f64(share))
        } else {
            None
        };
        if let Some(wait) = wait {
            std::thread::sleep(wait);
            signal(&child, libc::SIGKILL);
        }
        let status = child.wait().unwrap();
        let when = if t == 0 {
            "start".into()
        } else {
            format!("frame {target}")
        };
        println!("try {t}: from frame {done}, killed {wait:?} after {when}: {status:?}");
        if status.code() == Some(0) {
            break;
        }
        assert_eq!(status.code(), None, "not killed: {status:?}");
        kills += 1;
        // The kill may come before the first checkpoint.
        resumed = b.join("checkpoint.bin").exists();
    }
    assert!(kills >= 3, "too few kills landed ({kills})");
    run_ok(&b, if resumed { &["--resume"] } else { &[] });
    assert_same_outputs(a, &b);
}

#[test]
fn ctrl_c_saves_a_checkpoint_and_exits_130() {
    let a = reference();
    for (name, sig, code, twice) in [
        ("sigint", libc::SIGINT, 130, false),
        ("sigterm", libc::SIGTERM, 143, false),
        ("sigint-twice", libc::SIGINT, 130, true),
    ] {
        let b = fresh(name);
        let mut child = powder(&b, &["--checkpoint-every", "4"]).spawn().unwrap();
        assert!(wait_for_frame(&mut child, &b, 6), "{name}: ended early");
        signal(&child, sig);
        if twice {
            // The second stops at once; the last checkpoint stays whole.
            std::thread::sleep(Duration::from_millis(2));
            signal(&child, sig);
        }
        let o = child.wait_with_output().unwrap();
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(code), "{name}: {err}");
        let on_disk = frames_on_disk(&b);
        if !twice {
            // One line, with the command that resumes.
            assert_eq!(err.lines().count(), 1, "{name}: {err}");
            assert!(err.contains("--resume") && err.contains("interrupted after frame"));
            assert!(err.contains(b.to_str().unwrap()), "{err}");
            // The frame it was on is finished and saved, though not a multiple of 4.
            assert_eq!(checkpoint_frame(&b), on_disk, "{name}");
            assert!(on_disk >= 6);
        }
        run_ok(&b, &["--checkpoint-every", "4", "--resume"]);
        assert_same_outputs(a, &b);
    }
}

/// What a failed run printed: exit 1 and one line naming `path`.
fn assert_one_line_failure(o: &Output, path: &str) {
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.starts_with("error: ") && err.contains(path), "{err}");
}

/// The frames `out` has are whole and equal to the reference's; returns how many.
fn assert_frames_intact(out: &Path) -> u32 {
    let a = reference();
    let n = frames_on_disk(out);
    for f in 1..=n {
        let name = format!("particles/{f:04}.ply");
        let bytes = std::fs::read(out.join(&name)).unwrap();
        powder_io::ply::decode(&bytes).unwrap();
        assert!(bytes == std::fs::read(a.join(&name)).unwrap(), "{name}");
    }
    let temporaries: Vec<_> = files(out)
        .into_iter()
        .filter(|p| p.to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(temporaries.is_empty(), "{temporaries:?}");
    n
}

/// Runs with files limited to `bytes` (RLIMIT_FSIZE), and SIGXFSZ ignored so that a write
/// past it fails with EFBIG as on a full disk.
fn limited(mut cmd: Command, bytes: u64) -> Output {
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            let lim = libc::rlimit {
                rlim_cur: bytes,
                rlim_max: bytes,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd.output().unwrap()
}

fn size(p: &Path) -> u64 {
    std::fs::metadata(p).unwrap().len()
}

#[test]
fn a_full_disk_stops_with_one_line_and_whole_frames() {
    let a = reference();
    let ply = |f: u32| size(&a.join(format!("particles/{f:04}.ply")));
    // Files may grow to the largest of the first `j` frames (two if that works): the first
    // later frame with more particles is the one that fails.
    let (limit, fails) = (2..FRAMES)
        .chain([1])
        .find_map(|j| {
            let limit = (1..=j).map(ply).max().unwrap();
            (j + 1..=FRAMES)
                .find(|&f| ply(f) > limit)
                .map(|f| (limit, f))
        })
        .expect("the scene needs a frame larger than all before it");
    let b = fresh("disk-full");
    let o = limited(powder(&b, &["--checkpoint-every", "100"]), limit);
    assert_one_line_failure(&o, &format!("particles/{fails:04}.ply"));
    assert!(text(&o.stderr).contains("File too large"));
    assert_eq!(assert_frames_intact(&b), fails - 1);

    // The checkpoint is the largest file: it fails where the frames fit, and the last one
    // stays, so the run resumes from it.
    let limit = (1..=FRAMES).map(ply).max().unwrap() + 1;
    let c = fresh("checkpoint-full");
    run_ok(&c, &["--frames", "4"]);
    let o = limited(powder(&c, &["--resume", "--frames", "8"]), limit);
    assert_one_line_failure(&o, "checkpoint.bin");
    let err = text(&o.stderr);
    assert!(err.contains("frames 1 to 5 are complete"), "{err}");
    assert!(err.contains("--resume continues from frame 4"), "{err}");
    assert_eq!(assert_frames_intact(&c), 5);
    assert_eq!(checkpoint_frame(&c), 4);
    run_ok(&c, &["--resume"]);
    assert_same_outputs(a, &c);
}

#[test]
fn an_unwritable_folder_is_one_line() {
    // Below a regular file: no folder can be made there, for any user.
    let file = fresh("a-file");
    std::fs::write(&file, b"").unwrap();
    let o = powder(&file.join("out"), &[]).output().unwrap();
    assert_one_line_failure(&o, "a-file/out");

    // A folder without write permission. Root writes anyway, so as root the run drops to
    // `nobody`, where that user can reach the binary and the scene.
    let d = fresh("read-only");
    run_ok(&d, &["--frames", "3"]);
    let before = assert_frames_intact(&d);
    let mut cmd = powder(&d, &["--resume", "--frames", "6"]);
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        let probe = Command::new(BIN)
            .arg("validate")
            .arg(root().join("scene.toml"))
            .uid(65534)
            .gid(65534)
            .output()
            .unwrap();
        if !probe.status.success() {
            println!("skipped: user nobody cannot run the binary here");
            return;
        }
        cmd.uid(65534).gid(65534);
    }
    let lock = |mode| {
        use std::os::unix::fs::PermissionsExt;
        for dir in [d.clone(), d.join("particles"), d.join("smog")] {
            std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(mode)).unwrap();
        }
    };
    lock(0o555);
    let o = cmd.output().unwrap();
    lock(0o755);
    assert_one_line_failure(&o, &d.join("scene.toml").display().to_string());
    assert!(text(&o.stderr).contains("ermission denied"));
    assert_eq!(assert_frames_intact(&d), before);
    assert_eq!(checkpoint_frame(&d), 3);

    // Resuming where there is no checkpoint is a usage error.
    let e = fresh("no-checkpoint");
    let o = powder(&e, &["--resume"]).output().unwrap();
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("no checkpoint") && err.contains("checkpoint.bin"));
    assert!(!e.exists(), "a failed resume made the folder");
}

#[test]
fn a_changed_scene_is_not_resumed() {
    let d = fresh("changed");
    run_ok(&d, &["--frames", "2"]);
    // Same file name (so the same scene name), another seed.
    let changed = root().join("changed-scene/scene.toml");
    std::fs::create_dir_all(changed.parent().unwrap()).unwrap();
    std::fs::write(&changed, SCENE.replace("seed = 3", "seed = 4")).unwrap();
    let o = Command::new(BIN)
        .arg("run")
        .arg(&changed)
        .arg("--out")
        .arg(&d)
        .args(["--quiet", "--resume"])
        .output()
        .unwrap();
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("different scene"), "{err}");
    // More frames than the first run asked for are fine: the frame count is not the scene.
    run_ok(&d, &["--frames", "3", "--resume"]);
    assert_eq!(frames_on_disk(&d), 3);
    assert_eq!(checkpoint_frame(&d), 3);
}
