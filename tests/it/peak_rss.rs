//! Peak resident memory of runs at the limits (issue 13: any input inside
//! the limits peaks under 2 GB), measured in a child process with
//! `wait4(2)`'s `ru_maxrss`. The measured values are in docs/limits.md.

use std::path::Path;
use std::process::Command;

use crate::support::{root, Scratch, ScratchFile, EXE};

/// The budget for any input inside the default limits.
const BUDGET_KB: i64 = 2 * 1024 * 1024;

/// Run the CLI with `args`; its exit status and peak RSS in KiB.
///
/// Through `/usr/bin/time -f %M` where it exists: `exec` folds the
/// spawning process's own peak (this test binary's, raised by whatever
/// other test runs at the same time) into the child's `ru_maxrss`, whereas
/// `time`'s child is forked from the small `time` process. Without it, the
/// child's `wait4` figure (an upper bound).
#[cfg(target_os = "linux")]
fn peak_rss_kb(args: &[&str]) -> (i32, i64) {
    if Path::new("/usr/bin/time").exists() {
        let o = Command::new("/usr/bin/time")
            .args(["-f", "%M", EXE])
            .args(args)
            .stdout(std::process::Stdio::null())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        let kb = err
            .lines()
            .last()
            .and_then(|l| l.trim().parse::<i64>().ok())
            .unwrap_or_else(|| panic!("no %M from /usr/bin/time: {err}"));
        return (o.status.code().unwrap_or(-1), kb);
    }
    let child = Command::new(EXE)
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: a zeroed rusage is a valid value; wait4 writes it.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `pid` is our child, not yet reaped (`child` is never waited).
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut ru) };
    assert_eq!(r, pid, "wait4");
    std::mem::forget(child);
    let code = if libc::WIFEXITED(status) {
        libc::WEXITSTATUS(status)
    } else {
        -1
    };
    (code, ru.ru_maxrss)
}

/// A path that does not exist yet, in a fresh scratch folder.
fn tmp(name: &str) -> ScratchFile {
    Scratch::new(&format!("rss-{name}")).file("out")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `max_render_pixels`: a 4096 x 4096 render (the limit, 2^24 pixels).
#[cfg(target_os = "linux")]
#[test]
fn render_at_max_render_pixels() {
    let d = tmp("render");
    std::fs::create_dir_all(&d).unwrap();
    let chair = root().join("golden/meshes/toy_chair/chair.obj");
    let out = d.join("r.png");
    let (code, kb) = peak_rss_kb(&[
        "render",
        "--mesh",
        s(&chair),
        "--K",
        "3000,3000,2048,2048",
        "--pose",
        "1,0,0,0,-1,0,0,0,-1,0,0,2",
        "--size",
        "4096x4096",
        "-o",
        s(&out),
    ]);
    assert_eq!(code, 0);
    eprintln!("peak RSS render 4096x4096: {kb} KiB");
    assert!(kb < BUDGET_KB, "{kb} KiB");
    // Real work happened: the output is a 4096 x 4096 picture.
    let pic = focalpose::picture::Picture::load(&out).unwrap();
    assert_eq!((pic.height, pic.width), (4096, 4096));
    let _ = std::fs::remove_dir_all(&d);
}

/// `max_net_pixels`: an eval at a 2048 x 2048 network input (the limit,
/// 2^22 pixels), oracle predictor, one refiner iteration.
#[cfg(target_os = "linux")]
#[test]
fn eval_at_max_net_pixels() {
    let out = tmp("eval");
    let (code, kb) = peak_rss_kb(&[
        "eval",
        "--quiet",
        "--demo",
        "1",
        "--iterations",
        "1",
        "--net-size",
        "2048x2048",
        "--out",
        s(&out),
    ]);
    assert_eq!(code, 0);
    eprintln!("peak RSS eval --net-size 2048x2048: {kb} KiB");
    assert!(kb < BUDGET_KB, "{kb} KiB");
    assert!(out.join("table.md").exists());
    let _ = std::fs::remove_dir_all(&out);
}

/// `max_triangles`: a render of a mesh of 4,992,800 triangles (the limit
/// is 5 M). Slow (a 180 MB OBJ): `cargo test --release -- --ignored`.
#[cfg(target_os = "linux")]
#[test]
#[ignore]
fn mesh_at_max_triangles() {
    use std::io::Write;
    let d = tmp("mesh");
    std::fs::create_dir_all(&d).unwrap();
    let obj = d.join("big.obj");
    let n = 1581usize;
    let mut f = std::io::BufWriter::new(std::fs::File::create(&obj).unwrap());
    for i in 0..n {
        for j in 0..n {
            let (x, y) = (
                j as f64 / (n - 1) as f64 - 0.5,
                i as f64 / (n - 1) as f64 - 0.5,
            );
            writeln!(f, "v {x:.6} {y:.6} 0").unwrap();
        }
    }
    for i in 0..n - 1 {
        for j in 0..n - 1 {
            let a = i * n + j + 1;
            writeln!(
                f,
                "f {a} {} {}\nf {a} {} {}",
                a + 1,
                a + n + 1,
                a + n + 1,
                a + n
            )
            .unwrap();
        }
    }
    f.flush().unwrap();
    drop(f);
    let out = d.join("r.png");
    let (code, kb) = peak_rss_kb(&[
        "render",
        "--mesh",
        s(&obj),
        "--K",
        "300,300,160,120",
        "--pose",
        "1,0,0,0,-1,0,0,0,-1,0,0,2",
        "--size",
        "240x320",
        "-o",
        s(&out),
    ]);
    assert_eq!(code, 0);
    eprintln!("peak RSS render of a 4,992,800-triangle mesh: {kb} KiB");
    assert!(kb < BUDGET_KB, "{kb} KiB");
    let _ = std::fs::remove_dir_all(&d);
}

/// `run --dump` at the images level, oracle predictor, `iterations`
/// refiner iterations: exit status, peak RSS in KiB and the dump's size.
#[cfg(target_os = "linux")]
fn run_dump_rss(d: &Path, iterations: usize) -> (i32, i64, u64) {
    let img = root().join("golden/torch_reference/inputs/demo_observation.png");
    let chair = root().join("golden/meshes/toy_chair/chair.obj");
    let out = d.join(format!("run_{iterations}.safetensors"));
    let it = iterations.to_string();
    let (code, kb) = peak_rss_kb(&[
        "run",
        "--image",
        s(&img),
        "--mesh",
        s(&chair),
        "--box",
        "188,118,482,533",
        "--K",
        "720,720,320,320",
        "--profile",
        "release",
        "--mesh-points",
        "mesh-vertices",
        "--iterations",
        &it,
        "--oracle-pose",
        "1,0,0,0,-1,0,0,0,-1,0.05,0,2.2",
        "--oracle-K",
        "700,700,320,320",
        "--dump",
        s(&out),
    ]);
    let bytes = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
    let _ = std::fs::remove_file(&out);
    (code, kb, bytes)
}

/// `compare` and `run --replay` read dumps tensor by tensor (issue 13):
/// their peak memory does not follow the dump's size. Before, `compare` of
/// a dump with itself held both whole and a copy of each file's bytes while
/// parsing: 1.04 GB for a 352 MB dump of 300 iterations (14.8 MB after).
#[cfg(target_os = "linux")]
#[test]
fn compare_and_replay_memory_does_not_follow_the_dump_size() {
    let d = tmp("cmpdump");
    std::fs::create_dir_all(&d).unwrap();
    let img = root().join("golden/torch_reference/inputs/demo_observation.png");
    let chair = root().join("golden/meshes/toy_chair/chair.obj");
    let base = |extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = [
            "run",
            "--image",
            s(&img),
            "--mesh",
            s(&chair),
            "--box",
            "188,118,482,533",
            "--K",
            "720,720,320,320",
        ]
        .iter()
        .map(|x| x.to_string())
        .collect();
        a.extend(extra.iter().map(|x| x.to_string()));
        a
    };
    let mut peaks = Vec::new();
    // 100 iterations: a dump 6x that of 15 (the bug held 3x the dump).
    for it in ["15", "100"] {
        let dump = d.join(format!("d{it}.safetensors"));
        let mut a = base(&[
            "--profile",
            "release",
            "--mesh-points",
            "mesh-vertices",
            "--iterations",
            it,
            "--oracle-pose",
            "1,0,0,0,-1,0,0,0,-1,0.05,0,2.2",
            "--oracle-K",
            "700,700,320,320",
        ]);
        a.extend(["--dump".to_string(), s(&dump).to_string()]);
        let st = Command::new(EXE).args(&a).output().unwrap();
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
        let (cc, ck) = peak_rss_kb(&["compare", s(&dump), s(&dump)]);
        let replay = base(&["--replay", s(&dump)]);
        let replay: Vec<&str> = replay.iter().map(String::as_str).collect();
        let (rc, rk) = peak_rss_kb(&replay);
        assert_eq!((cc, rc), (0, 0), "{it} iterations");
        let bytes = std::fs::metadata(&dump).unwrap().len();
        eprintln!("{it} iterations ({bytes} B dump): compare {ck} KiB, replay {rk} KiB");
        peaks.push((bytes, ck, rk));
    }
    let ((b15, c15, r15), (b100, c100, r100)) = (peaks[0], peaks[1]);
    assert!(b100 > 5 * b15 && b15 > 10_000_000, "{b15} {b100}");
    assert!(c100 < c15 + 32 * 1024, "compare: {c15} KiB -> {c100} KiB");
    assert!(r100 < r15 + 32 * 1024, "replay: {r15} KiB -> {r100} KiB");
    let _ = std::fs::remove_dir_all(&d);
}

/// `run --dump` streams the dump (issue 13): peak memory does not grow with
/// the iteration count. Before, the loop kept every iteration's tensors
/// (about 3 MB each at the images level): 70 MB at 15 iterations, 705 MB
/// at 200 (docs/limits.md).
#[cfg(target_os = "linux")]
#[test]
fn run_dump_memory_does_not_grow_with_iterations() {
    let d = tmp("rundump");
    std::fs::create_dir_all(&d).unwrap();
    let (c15, kb15, b15) = run_dump_rss(&d, 15);
    let (c200, kb200, b200) = run_dump_rss(&d, 200);
    assert_eq!((c15, c200), (0, 0));
    eprintln!("peak RSS run --dump: 15 iterations {kb15} KiB, 200 iterations {kb200} KiB");
    // The dumps are real: 201 iterations hold ~12x the tensors of 16.
    assert!(b200 > 10 * b15 && b15 > 10_000_000, "{b15} {b200}");
    // 185 more iterations add ~550 MB of tensors; the peak may grow by
    // the metadata only.
    assert!(kb200 < kb15 + 32 * 1024, "{kb15} KiB -> {kb200} KiB");
    assert!(kb200 < BUDGET_KB);
    let _ = std::fs::remove_dir_all(&d);
}

/// `max_iterations`: `run --dump` at the limit (1 coarse + 999 refiner
/// iterations, a 1.17 GB dump). Slow: `cargo test --release -- --ignored`.
#[cfg(target_os = "linux")]
#[test]
#[ignore]
fn run_dump_at_max_iterations() {
    let d = tmp("rundump_max");
    std::fs::create_dir_all(&d).unwrap();
    let (code, kb, bytes) = run_dump_rss(&d, 999);
    assert_eq!(code, 0);
    eprintln!("peak RSS run --dump at 1000 iterations: {kb} KiB ({bytes} bytes of dump)");
    assert!(bytes > 1_000_000_000, "{bytes}");
    assert!(kb < 256 * 1024, "{kb} KiB");
    let _ = std::fs::remove_dir_all(&d);
}
