//! Deployment: the pipeline as a systemd service and as a Debian package.
//!
//! * The shipped unit file passes `systemd-analyze verify` (skipped, saying so, where the tool
//!   is missing); the supervisor speaks the service notification protocol: `READY=1` only once
//!   every stage is ready, `WATCHDOG=1` at half the watchdog interval while it runs,
//!   `STOPPING=1` and a clean exit on SIGTERM.
//! * The package (`deploy/package.sh`), built from this build's binary and unpacked into a
//!   scratch root, holds the binary, the configs (the pipeline config as a conffile), the shipped
//!   weights, the demo frames, the unit and the docs; the unpacked binary runs the pipeline on the
//!   unpacked demo with the unpacked weights, found beside it (`../share/flowssc`), from a folder
//!   outside the source tree. Skipped, saying so, where `dpkg-deb` is missing.
//! * The same package installed by `dpkg` itself into a scratch root with its own package
//!   database (`dpkg --root`, maintainer scripts run chrootless on that root, never the host):
//!   installed and configured, its service user created in the root by `systemd-sysusers`, an
//!   edited conffile kept across a reinstall, removed (the conffile stays) and purged.

mod cli_support;
// TEST ONLY stand-ins (the test transform) for the pipeline test: `--features test-kit` (README).
#[cfg(feature = "test-kit")]
mod pipeline_support;

use std::path::{Path, PathBuf};
use std::process::Command;

use cli_support::{BIN, ROOT, scratch};

/// The unit file as shipped.
const UNIT: &str = include_str!("../deploy/systemd/flowssc.service");

/// `systemd-analyze verify` of `unit` (written to `dir`): (success, what it printed).
fn verify(dir: &Path, unit: &str) -> Option<(bool, String)> {
    let path = dir.join("flowssc.service");
    std::fs::write(&path, unit).unwrap();
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&path)
        .output()
        .ok()?;
    let text =
        String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout);
    Some((out.status.success(), text))
}

#[test]
fn the_unit_file_passes_systemd_analyze_verify() {
    let dir = scratch("systemd", "verify");
    // The unit names the installed binary; verify checks that it is executable.
    let unit = UNIT.replace("/usr/bin/flowssc", BIN);
    let Some((ok, text)) = verify(&dir, &unit) else {
        eprintln!("SKIPPED: systemd-analyze is not installed on this machine (docs/deployment.md)");
        return;
    };
    assert!(
        ok && text.trim().is_empty(),
        "systemd-analyze verify: {text}"
    );
    for key in [
        "Type=notify",
        "WatchdogSec=",
        "Restart=on-failure",
        "TimeoutStopSec=",
    ] {
        assert!(UNIT.contains(key), "{key} missing from the unit");
    }
    // The check can fail: a typo is reported.
    let (_, text) = verify(&dir, &unit.replace("Type=notify", "Type=notifyy")).unwrap();
    assert!(text.contains("notifyy"), "{text}");
    std::fs::remove_dir_all(dir).unwrap();
}

/// Runs `cmd` to success; returns its stdout and stderr (panics with them otherwise).
fn run(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{cmd:?}: {:?}\n{text}", out.status);
    text
}

/// Whether `tool` can be run here.
fn has(tool: &str) -> bool {
    Command::new(tool).arg("--version").output().is_ok()
}

/// Builds the package of this build's binary into `dir/out` (uncompressed, for speed).
fn build_package(dir: &Path) -> PathBuf {
    let deb = run(Command::new("bash")
        .arg(Path::new(ROOT).join("deploy/package.sh"))
        .arg(dir.join("out"))
        .arg(BIN)
        .env("DEB_COMPRESSION", "none"));
    let deb = PathBuf::from(deb.lines().last().unwrap().trim());
    assert!(deb.is_file(), "{deb:?}");
    deb
}

#[test]
fn the_package_unpacks_into_a_root_that_runs_the_demo() {
    if !has("dpkg-deb") {
        eprintln!("SKIPPED: dpkg-deb is not installed on this machine (docs/deployment.md)");
        return;
    }
    let dir = scratch("deb", "pkg");
    let deb = build_package(&dir);
    let field = |name: &str| run(Command::new("dpkg-deb").arg("-f").arg(&deb).arg(name));
    assert_eq!(field("Package").trim(), "flowssc");
    assert_eq!(
        field("Version").trim(),
        env!("CARGO_PKG_VERSION"),
        "the package's version is the crate's"
    );
    let info = run(Command::new("dpkg-deb")
        .arg("-I")
        .arg(&deb)
        .arg("conffiles"));
    assert_eq!(info.trim(), "/etc/flowssc/pipeline.toml");

    let root = dir.join("root");
    run(Command::new("dpkg-deb").arg("-x").arg(&deb).arg(&root));
    for file in [
        "usr/bin/flowssc",
        "lib/systemd/system/flowssc.service",
        "etc/flowssc/pipeline.toml",
        "usr/share/flowssc/weights/edge/flowssc-edge.safetensors",
        "usr/share/flowssc/weights/edge/MODEL_CARD.md",
        "usr/share/flowssc/demo/sequences/08/image_2/000000.png",
        "usr/share/flowssc/demo/sequences/08/calib.txt",
        "usr/share/flowssc/models/edge.toml",
        "usr/share/flowssc/pipeline-service.toml",
        "usr/share/flowssc/camera-demo.toml",
        "usr/share/doc/flowssc/deployment.md",
    ] {
        assert!(root.join(file).is_file(), "{file} missing from the package");
    }
    let shipped =
        std::fs::read(Path::new(ROOT).join("weights/edge/flowssc-edge.safetensors")).unwrap();
    let packed =
        std::fs::read(root.join("usr/share/flowssc/weights/edge/flowssc-edge.safetensors"))
            .unwrap();
    assert!(
        shipped == packed,
        "the packaged weights differ from weights/edge"
    );
    let installed = std::fs::read_to_string(root.join("etc/flowssc/pipeline.toml")).unwrap();
    assert!(
        installed.contains("root = \"/usr/share/flowssc/demo\""),
        "{installed}"
    );

    // The producer-fed layout's camera is the packaged one, and it reads from there.
    let service = std::fs::read_to_string(root.join("usr/share/flowssc/pipeline-service.toml"))
        .unwrap()
        .replace(
            "/usr/share/flowssc",
            &root.join("usr/share/flowssc").display().to_string(),
        );
    let service = flowssc_stage::PipelineConfig::from_toml(&service, Path::new("service"))
        .expect("the packaged pipeline-service.toml parses");
    let camera = service.source.camera.clone().expect("with a camera");
    assert!(
        camera.starts_with(root.join("usr/share/flowssc")),
        "{camera:?}"
    );
    flowssc_scene::camera::Camera::read_toml(&camera).expect("its camera TOML reads");

    // The unpacked root stands in for `/`: the config's paths point into it, the prefix is
    // this test's own.
    let config = dir.join("pipeline.toml");
    let prefix = format!("fpsdeb{}_", std::process::id());
    std::fs::write(
        &config,
        installed
            .replace(
                "/usr/share/flowssc",
                &root.join("usr/share/flowssc").display().to_string(),
            )
            .replace("prefix = \"flowssc_\"", &format!("prefix = \"{prefix}\"")),
    )
    .unwrap();
    let out = dir.join("predictions");
    let log = run(Command::new(root.join("usr/bin/flowssc"))
        .args(["run", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .current_dir(&dir)
        .env("FLOWSSC_LOG", "info"));
    assert!(
        log.contains("usr/bin/../share/flowssc/weights/edge/flowssc-edge.safetensors"),
        "not the packaged weights:\n{log}"
    );
    for frame in ["000000", "000001", "000002"] {
        let label = out.join(format!("sequences/08/predictions/{frame}.label"));
        assert!(label.is_file(), "{label:?} missing\n{log}");
    }

    let unit = std::fs::read_to_string(root.join("lib/systemd/system/flowssc.service"))
        .unwrap()
        .replace(
            "/usr/bin/flowssc",
            &root.join("usr/bin/flowssc").display().to_string(),
        );
    if let Some((ok, text)) = verify(&dir, &unit) {
        assert!(
            ok && text.trim().is_empty(),
            "systemd-analyze verify: {text}"
        );
    } else {
        eprintln!("SKIPPED (part): systemd-analyze is not installed; the unit was not verified");
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn dpkg_installs_removes_and_purges_the_package_in_a_scratch_root() {
    if !has("dpkg") || !has("dpkg-deb") {
        eprintln!("SKIPPED: dpkg is not installed on this machine (docs/deployment.md)");
        return;
    }
    let dir = scratch("deb", "dpkg");
    let deb = build_package(&dir);
    let root = dir.join("root");
    let admin = root.join("var/lib/dpkg");
    for sub in ["updates", "info"] {
        std::fs::create_dir_all(admin.join(sub)).unwrap();
    }
    std::fs::write(admin.join("status"), "").unwrap();
    // `--force-depends`: the scratch database knows no libc6 (the host's runs the binary);
    // `--force-not-root`: no privileges needed; scripts run on the root (DPKG_ROOT), chrootless.
    let dpkg = |args: &[&str]| {
        let mut cmd = Command::new("dpkg");
        cmd.arg(format!("--root={}", root.display()))
            .args([
                "--force-script-chrootless",
                "--force-not-root",
                "--force-depends",
            ])
            .args(args);
        run(&mut cmd)
    };
    let status = || {
        let out = Command::new("dpkg")
            .arg(format!("--root={}", root.display()))
            .args(["-s", "flowssc"])
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let deb_arg = deb.display().to_string();
    dpkg(&["-i", &deb_arg]);
    assert!(
        status().contains("Status: install ok installed"),
        "{}",
        status()
    );
    for file in [
        "usr/bin/flowssc",
        "lib/systemd/system/flowssc.service",
        "usr/lib/sysusers.d/flowssc.conf",
        "usr/share/flowssc/weights/edge/flowssc-edge.safetensors",
    ] {
        assert!(root.join(file).is_file(), "{file} not installed");
    }
    let listed = dpkg(&["-L", "flowssc"]);
    assert!(listed.contains("/usr/bin/flowssc"), "{listed}");
    if has("systemd-sysusers") {
        let passwd = std::fs::read_to_string(root.join("etc/passwd")).unwrap_or_default();
        assert!(
            passwd.lines().any(|l| l.starts_with("flowssc:")),
            "no service user in the root: {passwd}"
        );
    } else {
        eprintln!("SKIPPED (part): systemd-sysusers is not installed; no service user checked");
    }
    let conffile = root.join("etc/flowssc/pipeline.toml");
    let edited = std::fs::read_to_string(&conffile).unwrap() + "# edited by the operator\n";
    std::fs::write(&conffile, &edited).unwrap();
    dpkg(&["-i", &deb_arg]);
    assert_eq!(
        std::fs::read_to_string(&conffile).unwrap(),
        edited,
        "a reinstall overwrote the operator's config"
    );
    dpkg(&["-r", "flowssc"]);
    assert!(!root.join("usr/bin/flowssc").exists());
    assert!(conffile.is_file(), "removal must keep the conffile");
    assert!(
        status().contains("Status: deinstall ok config-files"),
        "{}",
        status()
    );
    dpkg(&["-P", "flowssc"]);
    assert!(!conffile.exists(), "purge must remove the conffile");
    assert!(status().is_empty(), "{}", status());
    std::fs::remove_dir_all(dir).unwrap();
}

/// The supervisor's notifications, from a real pipeline (the test transform).
#[cfg(feature = "test-kit")]
mod notification {
    use std::os::unix::net::UnixDatagram;
    use std::process::Command;
    use std::time::{Duration, Instant};

    use flowssc_stage::Mode;

    use super::pipeline_support::*;

    /// Collects the datagrams that arrive on `socket` into `got` until `done` holds for them
    /// (bounded by `PATIENCE`); `false` when it never does.
    fn receive_until(
        socket: &UnixDatagram,
        got: &mut Vec<String>,
        done: impl Fn(&[String]) -> bool,
    ) -> bool {
        let give_up = Instant::now() + PATIENCE;
        let mut buf = [0u8; 1024];
        while !done(got) {
            if Instant::now() > give_up {
                return false;
            }
            if let Ok(n) = socket.recv(&mut buf) {
                got.push(String::from_utf8_lossy(&buf[..n]).into_owned());
            }
        }
        true
    }

    #[test]
    fn the_supervisor_notifies_ready_watchdog_and_stopping() {
        let mut config = test_config("sdnotify", 0);
        config.mode = Mode::Live;
        config.source.rate_hz = 20.0;
        let (dir, path) = write_config(&config);
        let socket_path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&socket_path);
        let socket = UnixDatagram::bind(&socket_path).unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let log = dir.join("supervisor.log");
        let mut child = Command::new(env!("CARGO_BIN_EXE_flowssc"))
            .args(["stage", "supervisor", "--config"])
            .arg(&path)
            .env("NOTIFY_SOCKET", &socket_path)
            .env("WATCHDOG_USEC", "300000")
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let log_text = || std::fs::read_to_string(&log).unwrap_or_default();
        let mut got = Vec::new();
        let ready = |m: &[String]| m.iter().any(|s| s.starts_with("READY=1"));
        assert!(
            receive_until(&socket, &mut got, ready),
            "{got:?}\n{}",
            log_text()
        );
        // Ready means every stage is up.
        let nodes = flowssc_wire::list_nodes(&config.transport).unwrap();
        for stage in ["ingest", "coarse", "refine", "decode"] {
            let name = format!("flowssc-{stage}");
            assert!(
                nodes.iter().any(|n| n.alive && n.name == name),
                "{stage} not up at READY: {nodes:?}"
            );
        }
        let after_ready = got.len();
        let pets = |m: &[String]| {
            m[after_ready..]
                .iter()
                .filter(|s| *s == "WATCHDOG=1\n")
                .count()
                >= 3
        };
        assert!(
            receive_until(&socket, &mut got, pets),
            "{got:?}\n{}",
            log_text()
        );

        send_signal(child.id() as i32, libc::SIGTERM);
        let stopping = |m: &[String]| m.iter().any(|s| s.starts_with("STOPPING=1"));
        assert!(
            receive_until(&socket, &mut got, stopping),
            "{got:?}\n{}",
            log_text()
        );
        let give_up = Instant::now() + PATIENCE;
        let status = loop {
            if let Some(status) = child.try_wait().unwrap() {
                break Some(status);
            }
            if Instant::now() > give_up {
                let _ = child.kill();
                break None;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        assert!(
            status.is_some_and(|s| s.success()),
            "{status:?}\n{}",
            log_text()
        );
        assert_eq!(
            got.iter()
                .filter(|s| ready(std::slice::from_ref(s)))
                .count(),
            1,
            "{got:?}"
        );
        assert!(
            shm_files(&config.transport.prefix).is_empty(),
            "shared memory left"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }
}
