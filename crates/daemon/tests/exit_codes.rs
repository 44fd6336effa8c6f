//! The exit codes of both binaries, as documented: usage errors are 64 (sysexits EX_USAGE) in
//! `selfsensed` and `selfsense` alike, never the daemon's 2 (config); `--help`, the man pages
//! and the systemd unit say the same as `selfsense_daemon::EXIT_CODES`.

mod common;

use std::process::{Command, Output};

use selfsense_daemon::{EXIT_CODES, EXIT_CONFIG, EXIT_OK, EXIT_OUTPUT_LOST, EXIT_USAGE};

fn run(bin: std::path::PathBuf, args: &[&str]) -> Output {
    Command::new(bin)
        .args(args)
        .output()
        .expect("starting the binary")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn usage_errors_exit_64_in_both_binaries() {
    for (bin, args) in [
        (common::selfsensed(), &["--bogus"][..]),
        (common::selfsensed(), &[][..]),
        (common::selfsensed(), &["--config"][..]),
        (common::selfsense(), &[][..]),
        (common::selfsense(), &["bogus"][..]),
        (common::selfsense(), &["status", "--channel", "x"][..]),
        (common::selfsense(), &["mode", "sideways"][..]),
    ] {
        let out = run(bin.clone(), args);
        assert_eq!(
            out.status.code(),
            Some(i32::from(EXIT_USAGE)),
            "{} {args:?}: {}",
            bin.display(),
            text(&out.stderr)
        );
        assert!(out.stdout.is_empty() && !out.stderr.is_empty(), "{args:?}");
    }
    // The config error keeps its own code.
    let dir = tempfile::tempdir().unwrap();
    let out = run(
        common::selfsensed(),
        &["--config", dir.path().join("none.toml").to_str().unwrap()],
    );
    assert_eq!(out.status.code(), Some(i32::from(EXIT_CONFIG)));
}

#[test]
fn help_and_version_exit_0_and_help_lists_every_code() {
    let out = run(common::selfsensed(), &["--help"]);
    assert_eq!(out.status.code(), Some(i32::from(EXIT_OK)));
    let help = text(&out.stdout);
    for c in EXIT_CODES {
        let line = format!("{:>3}  {}", c.code, c.meaning);
        assert!(
            help.contains(&line),
            "selfsensed --help lacks {line:?}:\n{help}"
        );
    }
    let out = run(common::selfsense(), &["--help"]);
    assert_eq!(out.status.code(), Some(0));
    let help = text(&out.stdout);
    assert!(
        help.contains("Exit codes:\n    0  success\n    1  ") && help.contains("\n   64  bad"),
        "{help}"
    );
    assert_eq!(
        run(common::selfsense(), &["--version"]).status.code(),
        Some(0)
    );
}

/// The unit does not restart after the codes whose meaning says so: 5 (outputs lost) and 64
/// (bad arguments); a config error (2) is restarted, since the card may appear late.
#[test]
fn unit_restart_prevention_matches_the_codes() {
    let unit = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../systemd/selfsensed.service"),
    )
    .unwrap();
    let mut in_unit: Vec<u8> = unit
        .lines()
        .filter_map(|l| l.strip_prefix("RestartPreventExitStatus="))
        .flat_map(|v| v.split_whitespace().map(|c| c.parse::<u8>().unwrap()))
        .collect();
    in_unit.sort();
    let mut documented: Vec<u8> = EXIT_CODES
        .iter()
        .filter(|c| c.meaning.contains("systemd does not restart"))
        .map(|c| c.code)
        .collect();
    documented.sort();
    assert_eq!(in_unit, documented);
    assert_eq!(in_unit, [EXIT_OUTPUT_LOST, EXIT_USAGE]);
}

#[test]
fn man_pages_and_completions_of_both_binaries() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    let out = run(common::selfsensed(), &["--man", d]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let page = std::fs::read_to_string(dir.path().join("selfsensed.1")).unwrap();
    assert!(page.contains(".SH \"EXIT STATUS\""), "{page}");
    for c in EXIT_CODES {
        assert!(
            page.contains(&format!(".TP\n\\fB{}\\fR\n", c.code)),
            "{page}"
        );
    }
    assert!(page.contains("\\-\\-check") && page.contains("selfsense(1)"));
    assert!(
        !page.contains("\\-\\-man"),
        "hidden options stay out: {page}"
    );

    let out = run(common::selfsense(), &["man", d]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let page = std::fs::read_to_string(dir.path().join("selfsense.1")).unwrap();
    assert!(page.contains(".TP\n\\fB64\\fR\nbad arguments"), "{page}");
    assert!(page.contains("selfsense\\-status(1)") && page.contains("selfsensed(1)"));
    assert!(dir.path().join("selfsense-record-start.1").exists());
    assert!(!dir.path().join("selfsense-man.1").exists());

    for shell in ["bash", "zsh", "fish"] {
        for (bin, args) in [
            (common::selfsense(), vec!["completions", shell]),
            (common::selfsensed(), vec!["--completions", shell]),
        ] {
            let out = run(bin.clone(), &args);
            assert_eq!(out.status.code(), Some(0), "{args:?}");
            let name = bin.file_name().unwrap().to_str().unwrap().to_owned();
            let script = text(&out.stdout);
            assert!(
                script.contains(&name) && script.len() > 200,
                "{args:?}: {script}"
            );
        }
    }
    let out = run(common::selfsense(), &["completions", "bash"]);
    assert!(text(&out.stdout).contains("record"));
}
