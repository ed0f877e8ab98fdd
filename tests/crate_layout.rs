//! The crate graph the README draws, held against every member's `Cargo.toml`: the stage
//! framework sits on the wire layer only; the four stages build on the framework, the model and
//! the scene data, never on each other or on the supervisor; the supervisor never on a stage;
//! the shared library crates never on a service; and production dependencies never name the
//! test kit (it is a dev-dependency or an optional feature); nothing depends on the fuzz harness
//! (`flowssc-fuzzing`, a leaf for `fuzz/`).

use std::collections::BTreeMap;
use std::path::Path;

/// The internal (`flowssc-*`) dependencies of one member, by section.
struct Member {
    normal: Vec<String>,
    optional: Vec<String>,
}

fn members() -> BTreeMap<String, Member> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut out = BTreeMap::new();
    let mut dirs = vec![root.to_path_buf()];
    for group in ["shared", "services"] {
        for entry in std::fs::read_dir(root.join(group)).unwrap() {
            let dir = entry.unwrap().path();
            if dir.join("Cargo.toml").exists() {
                dirs.push(dir);
            }
        }
    }
    for dir in dirs {
        let text = std::fs::read_to_string(dir.join("Cargo.toml")).unwrap();
        let manifest: toml::Table = toml::from_str(&text).unwrap();
        let name = manifest["package"]["name"].as_str().unwrap().to_owned();
        let mut member = Member {
            normal: Vec::new(),
            optional: Vec::new(),
        };
        if let Some(deps) = manifest.get("dependencies").and_then(|d| d.as_table()) {
            for (dep, spec) in deps {
                if !dep.starts_with("flowssc-") {
                    continue;
                }
                let optional = spec
                    .get("optional")
                    .and_then(|o| o.as_bool())
                    .unwrap_or(false);
                if optional {
                    member.optional.push(dep.clone());
                } else {
                    member.normal.push(dep.clone());
                }
            }
        }
        out.insert(name, member);
    }
    out
}

const STAGES: [&str; 4] = [
    "flowssc-ingest",
    "flowssc-coarse",
    "flowssc-refine",
    "flowssc-decode",
];
const SHARED: [&str; 7] = [
    "flowssc-wire",
    "flowssc-producer",
    "flowssc-kernels",
    "flowssc-model",
    "flowssc-scene",
    "flowssc-stage",
    "flowssc-testkit",
];

#[test]
fn every_crate_depends_only_in_the_direction_the_architecture_draws() {
    let members = members();
    for expected in STAGES
        .iter()
        .chain(&["flowssc-supervisor", "flowssc-stage"])
    {
        assert!(
            members.contains_key(*expected),
            "{expected} is not a member"
        );
    }
    let mut wrong = Vec::new();
    for (name, member) in &members {
        let all = member.normal.iter().chain(&member.optional);
        for dep in all {
            let rule = if name == "flowssc-stage" && dep != "flowssc-wire" {
                Some("the stage framework depends on the wire layer only")
            } else if STAGES.contains(&name.as_str())
                && (STAGES.contains(&dep.as_str()) || dep == "flowssc-supervisor")
            {
                Some("a stage never depends on another stage or on the supervisor")
            } else if name == "flowssc-supervisor" && STAGES.contains(&dep.as_str()) {
                Some("the supervisor never depends on a stage")
            } else if SHARED.contains(&name.as_str()) && !SHARED.contains(&dep.as_str()) {
                Some("a shared library crate never depends on a service")
            } else {
                None
            };
            if let Some(rule) = rule {
                wrong.push(format!("{name} -> {dep}: {rule}"));
            }
        }
        if member
            .normal
            .iter()
            .chain(&member.optional)
            .any(|d| d == "flowssc-fuzzing")
        {
            wrong.push(format!(
                "{name} -> flowssc-fuzzing: the fuzz harness is a leaf only fuzz/ and its own tests use"
            ));
        }
        if member.normal.iter().any(|d| d == "flowssc-testkit") {
            wrong.push(format!(
                "{name} -> flowssc-testkit: production code never links the test kit (make it a dev-dependency or an optional feature)"
            ));
        }
    }
    assert!(
        wrong.is_empty(),
        "dependency rules broken:\n{}",
        wrong.join("\n")
    );
}

#[test]
fn release_builds_leave_the_test_kit_out() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("Cargo.toml")).unwrap();
    let manifest: toml::Table = toml::from_str(&text).unwrap();
    let kit = &manifest["dependencies"]["flowssc-testkit"];
    assert_eq!(
        kit.get("optional").and_then(|o| o.as_bool()),
        Some(true),
        "the binary takes flowssc-testkit only with its test-kit feature"
    );
    let features = manifest["features"].as_table().unwrap();
    let default = features
        .get("default")
        .and_then(|d| d.as_array())
        .cloned()
        .unwrap_or_default();
    assert!(
        !default.iter().any(|f| f.as_str() == Some("test-kit")),
        "test-kit must not be a default feature (release builds would carry it)"
    );
}

/// The fault and pipeline tests are compiled only with the kit: a run without it would skip
/// them silently, so this one fails instead.
#[cfg(not(feature = "test-kit"))]
#[test]
fn the_suite_runs_with_the_test_kit() {
    panic!("run the tests with the README's command (cargo test --workspace --features test-kit)");
}
