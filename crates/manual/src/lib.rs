//! The manual of the selfsense binaries, made from their clap definitions: the exit codes
//! (one table per binary, shown by `--help` and in the man page's EXIT STATUS), the man pages
//! (clap_mangen: one page per command and visible subcommand, `selfsense-record.1` for
//! `selfsense record`), the shell completions (clap_complete), and argument parsing that
//! exits with [`EXIT_USAGE`] instead of clap's 2.
//!
//! The Debian package (`scripts/package.sh`) calls the binaries' hidden generators:
//! `selfsense man DIR`, `selfsense completions SHELL`, `selfsensed --man DIR`,
//! `selfsensed --completions SHELL`. Both binaries install their log subscriber with
//! [`init_logging`]. No workspace dependencies; never on the RT thread.
#![forbid(unsafe_code)]

use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{CommandFactory, Parser};
use clap_mangen::roff::{bold, roman, Roff};
use clap_mangen::Man;

pub use clap_complete::Shell;

/// Installs the log subscriber of a binary: every `tracing` event of it and its libraries
/// (faults at `error`, stalls, a reader's anomalies and recorder problems at `warn`) goes to
/// stderr (the daemon's log: journald under systemd), from `default_level` up, or as
/// `$SELFSENSE_LOG` (else `$RUST_LOG`) filters.
pub fn init_logging(default_level: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_env("SELFSENSE_LOG")
        .or_else(|_| tracing_subscriber::EnvFilter::try_from_default_env())
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_level));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .without_time()
        .with_target(false)
        .with_ansi(false)
        .try_init();
}

/// Exit code of a usage error (unknown option, missing or malformed argument): sysexits'
/// `EX_USAGE`, in both binaries, so that it never collides with the daemon's small codes
/// (2 is its config error).
pub const EXIT_USAGE: u8 = 64;

/// One exit code of a binary and what it means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExitStatus {
    /// The code.
    pub code: u8,
    /// What it means, one sentence.
    pub meaning: &'static str,
}

/// The exit codes as the text after `--help`: a heading and one line per code.
pub fn exit_codes_help(codes: &[ExitStatus]) -> String {
    let mut s = String::from("Exit codes:\n");
    for c in codes {
        s.push_str(&format!("  {:>3}  {}\n", c.code, c.meaning));
    }
    s.pop();
    s
}

/// Parses the process arguments: `--help` and `--version` print and exit 0 (as clap does), a
/// usage error prints clap's message and gives [`EXIT_USAGE`] as the `Err`.
pub fn parse<P: Parser>() -> Result<P, ExitCode> {
    parse_from(std::env::args_os())
}

/// [`parse`] over the given arguments (the first is the program's name).
pub fn parse_from<P, I, T>(args: I) -> Result<P, ExitCode>
where
    P: Parser,
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    P::try_parse_from(args).map_err(|e| {
        // Printing to a closed stdout or stderr is not worth another error.
        let _ = e.print();
        if e.use_stderr() {
            ExitCode::from(EXIT_USAGE)
        } else {
            ExitCode::SUCCESS
        }
    })
}

/// Writes the completion script of `P`'s command for `shell` to `out`.
pub fn completions<P: CommandFactory>(shell: Shell, out: &mut dyn Write) {
    let mut cmd = P::command();
    let name = cmd.get_name().to_owned();
    clap_complete::generate(shell, &mut cmd, name, out);
}

/// Writes the man pages of `P` into `dir` (created): `NAME.1` for the command and
/// `NAME-SUB.1` for each visible subcommand, at any depth, each with its options, its
/// subcommands, the exit codes and SEE ALSO. Returns the files written.
pub fn man_pages<P: CommandFactory>(
    dir: &Path,
    codes: &[ExitStatus],
    see_also: &[&str],
) -> io::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let mut cmd = P::command().disable_help_subcommand(true);
    cmd.build();
    let root = cmd.get_name().to_owned();
    let mut written = Vec::new();
    write_pages(&cmd, &root, dir, codes, see_also, &mut written)?;
    Ok(written)
}

fn write_pages(
    cmd: &clap::Command,
    root: &str,
    dir: &Path,
    codes: &[ExitStatus],
    see_also: &[&str],
    written: &mut Vec<PathBuf>,
) -> io::Result<()> {
    let page = Man::new(cmd.clone()).manual("selfsense");
    let path = dir.join(page.get_filename());
    let mut out = Vec::new();
    page.render_title(&mut out)?;
    page.render_name_section(&mut out)?;
    page.render_synopsis_section(&mut out)?;
    page.render_description_section(&mut out)?;
    if cmd.get_arguments().any(|a| !a.is_hide_set()) {
        page.render_options_section(&mut out)?;
    }
    let subs: Vec<&clap::Command> = cmd.get_subcommands().filter(|s| !s.is_hide_set()).collect();
    if !subs.is_empty() {
        page.render_subcommands_section(&mut out)?;
    }
    // The after-help is the exit code table: rendered below as its own section, not as
    // clap_mangen's EXTRA.
    exit_status_section(codes).to_writer(&mut out)?;
    if cmd.get_version().is_some() {
        page.render_version_section(&mut out)?;
    }
    let is_root = cmd.get_name() == root;
    let mut refs: Vec<String> = Vec::new();
    if !is_root {
        refs.push(format!("{root}(1)"));
    }
    refs.extend(see_also.iter().map(|s| s.to_string()));
    if !refs.is_empty() {
        let mut r = Roff::new();
        r.control("SH", ["SEE ALSO"]).text([roman(refs.join(", "))]);
        r.to_writer(&mut out)?;
    }
    std::fs::write(&path, dedup_preamble(&String::from_utf8_lossy(&out)))?;
    written.push(path);
    for sub in subs {
        write_pages(sub, root, dir, codes, see_also, written)?;
    }
    Ok(())
}

/// Each of clap_mangen's section renderers starts with the same two-line preamble (the
/// apostrophe string): keep the first.
fn dedup_preamble(page: &str) -> String {
    const PREAMBLE: [&str; 2] = [".ie \\n(.g .ds Aq \\(aq", ".el .ds Aq '"];
    let mut seen = [false; 2];
    let mut s = String::with_capacity(page.len());
    for line in page.lines() {
        if let Some(i) = PREAMBLE.iter().position(|p| *p == line) {
            if std::mem::replace(&mut seen[i], true) {
                continue;
            }
        }
        s.push_str(line);
        s.push('\n');
    }
    s
}

fn exit_status_section(codes: &[ExitStatus]) -> Roff {
    let mut r = Roff::new();
    r.control("SH", ["EXIT STATUS"]);
    for c in codes {
        r.control("TP", [])
            .text([bold(c.code.to_string())])
            .text([roman(c.meaning)]);
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A command with a hidden and a nested subcommand, like the CLI.
    #[derive(Debug, Parser)]
    #[command(name = "demo", version, about = "A demo", after_help = exit_codes_help(CODES))]
    struct Demo {
        #[command(subcommand)]
        cmd: Sub,
    }

    #[derive(Debug, clap::Subcommand)]
    enum Sub {
        /// Run it.
        Run {
            /// How fast.
            #[arg(long)]
            rate: u32,
        },
        /// Nested.
        #[command(subcommand)]
        Group(Inner),
        /// Not in the manual.
        #[command(hide = true)]
        Secret,
    }

    #[derive(Debug, clap::Subcommand)]
    enum Inner {
        /// Inner one.
        One,
    }

    const CODES: &[ExitStatus] = &[
        ExitStatus {
            code: 0,
            meaning: "success",
        },
        ExitStatus {
            code: EXIT_USAGE,
            meaning: "bad arguments",
        },
    ];

    #[test]
    fn usage_errors_exit_64_and_help_exits_0() {
        assert_eq!(
            parse_from::<Demo, _, _>(["demo", "run", "--rate", "x"]).unwrap_err(),
            ExitCode::from(EXIT_USAGE)
        );
        assert_eq!(
            parse_from::<Demo, _, _>(["demo", "--bogus"]).unwrap_err(),
            ExitCode::from(EXIT_USAGE)
        );
        assert_eq!(
            parse_from::<Demo, _, _>(["demo", "--help"]).unwrap_err(),
            ExitCode::SUCCESS
        );
        assert!(parse_from::<Demo, _, _>(["demo", "run", "--rate", "3"]).is_ok());
    }

    #[test]
    fn help_lists_the_exit_codes() {
        let help = Demo::command().render_long_help().to_string();
        assert!(
            help.contains("Exit codes:\n    0  success\n   64  bad arguments"),
            "{help}"
        );
    }

    #[test]
    fn man_pages_for_every_visible_command_with_exit_status() {
        let dir = tempfile::tempdir().unwrap();
        let files = man_pages::<Demo>(dir.path(), CODES, &["other(1)"]).unwrap();
        let mut names: Vec<String> = files
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(
            names,
            ["demo-group-one.1", "demo-group.1", "demo-run.1", "demo.1"]
        );
        let root = std::fs::read_to_string(dir.path().join("demo.1")).unwrap();
        assert!(root.contains("\n.TH demo 1 "), "{root}");
        assert_eq!(root.matches(".ds Aq").count(), 2, "{root}");
        assert!(
            root.contains(
                ".SH \"EXIT STATUS\"\n.TP\n\\fB0\\fR\nsuccess\n.TP\n\\fB64\\fR\nbad arguments"
            ),
            "{root}"
        );
        assert!(
            !root.contains("EXTRA") && !root.contains("secret"),
            "{root}"
        );
        assert!(root.contains("demo\\-run(1)"), "{root}");
        let run = std::fs::read_to_string(dir.path().join("demo-run.1")).unwrap();
        assert!(
            run.contains("\\-\\-rate") && run.contains("demo(1), other(1)"),
            "{run}"
        );
    }

    #[test]
    fn completions_for_the_three_shells() {
        for (shell, marker) in [
            (Shell::Bash, "complete -F"),
            (Shell::Zsh, "#compdef demo"),
            (Shell::Fish, "complete -c demo"),
        ] {
            let mut out = Vec::new();
            completions::<Demo>(shell, &mut out);
            let s = String::from_utf8(out).unwrap();
            assert!(s.contains(marker) && s.contains("run"), "{shell}: {s}");
        }
    }
}
