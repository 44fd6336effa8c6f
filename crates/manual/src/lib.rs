//! The manual of the selfsense binaries, made from their clap definitions: the exit codes
//! (one table per binary, shown by `--help` and in the man page's EXIT STATUS), the man pages
//! (clap_mangen: one page per command and visible subcommand, `selfsense-record.1` for
//! `selfsense record`), the shell completions (clap_complete), and argument parsing that
//! exits with [`EXIT_USAGE`] instead of clap's 2.
//!
//! The Debian package (`scripts/package.sh`) calls the binaries' hidden generators:
//! `selfsense man DIR`, `selfsense completions SHELL`, `selfsensed --man DIR`,
//! `selfsensed --completions SHELL`. The CLI installs its log subscriber with
//! [`init_logging`] (stderr), the daemon with [`init_daemon_logging`] (journald under
//! systemd, with priorities; stderr otherwise). No workspace dependencies; never on the RT
//! thread.
#![forbid(unsafe_code)]

use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{CommandFactory, Parser};
use clap_mangen::roff::{bold, roman, Roff};
use clap_mangen::Man;
use tracing_subscriber::{reload, EnvFilter, Registry};

pub use clap_complete::Shell;

/// Installs the log subscriber of a command-line tool: every `tracing` event of it and its
/// libraries (a reader's anomalies and recorder problems at `warn`) goes to stderr as
/// `LEVEL message`, from `default_level` up, or as `$SELFSENSE_LOG` (else `$RUST_LOG`)
/// filters. The daemon uses [`init_daemon_logging`].
pub fn init_logging(default_level: &str) {
    let (filter, _) = env_filter(default_level);
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .without_time()
        .with_target(false)
        .with_ansi(false)
        .try_init();
}

/// The environment variables that set the log filter, the first set one winning.
pub const LOG_ENV: [&str; 2] = ["SELFSENSE_LOG", "RUST_LOG"];

/// Where the daemon's log goes (`selfsensed --log`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LogTarget {
    /// journald when stderr is the journal's stream (systemd sets `$JOURNAL_STREAM` to the
    /// device and inode of that stream; a child whose stderr was redirected elsewhere does not
    /// match), stderr otherwise.
    #[default]
    Auto,
    /// The journal's native protocol, one datagram per event with its `PRIORITY` (error 3,
    /// warning 4, info 5, debug 6, trace 7); stderr if the journal's socket cannot be reached.
    Journald,
    /// stderr, one line per event: `LEVEL target: message`.
    Stderr,
}

/// What [`init_daemon_logging`] set up: where the log goes and who chose the level filter.
#[derive(Debug)]
pub struct Logging {
    handle: Option<reload::Handle<EnvFilter, Registry>>,
    env: Option<&'static str>,
    journald: bool,
}

impl Logging {
    /// Events go to journald (else to stderr).
    pub fn journald(&self) -> bool {
        self.journald
    }

    /// The environment variable that set the level filter, if one did.
    pub fn filter_from_env(&self) -> Option<&'static str> {
        self.env
    }

    /// Sets the level filter from a config (`daemon.log_level`) unless the environment set
    /// one, which wins. Returns whether it applied; `Err` says why the directives are bad.
    pub fn set_config_filter(&self, directives: &str) -> Result<bool, String> {
        let filter = parse_filter(directives)?;
        if self.env.is_some() {
            return Ok(false);
        }
        match &self.handle {
            Some(h) => h
                .reload(filter)
                .map(|()| true)
                .map_err(|e| format!("the log filter could not be changed: {e}")),
            None => Ok(false),
        }
    }
}

/// Checks a level filter as `$SELFSENSE_LOG` and `daemon.log_level` take it: `info`, `warn`,
/// `debug,selfsense_record=trace`, ... (tracing-subscriber's `EnvFilter` directives).
pub fn parse_filter(directives: &str) -> Result<EnvFilter, String> {
    // EnvFilter takes a bare word as a target at every level: `wran` would silence every
    // other target. A bare word must be a level here.
    const LEVELS: [&str; 6] = ["off", "error", "warn", "info", "debug", "trace"];
    for d in directives
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
    {
        if !d.contains('=')
            && !d.contains('[')
            && !LEVELS.contains(&d.to_ascii_lowercase().as_str())
        {
            return Err(format!(
                "'{directives}': '{d}' is not a level (off, error, warn, info, debug, trace; or \
                 TARGET=LEVEL)"
            ));
        }
    }
    EnvFilter::builder()
        .with_regex(false)
        .parse(directives)
        .map_err(|e| {
            format!("'{directives}': {e} (write a level such as info or warn, or directives such as info,selfsense_record=debug)")
        })
}

/// The filter of the environment ([`LOG_ENV`]), else `default_level`; with the variable that
/// set it, and an error text when a set variable was refused.
fn env_filter(default_level: &str) -> (EnvFilter, Result<Option<&'static str>, String>) {
    for var in LOG_ENV {
        if let Ok(v) = std::env::var(var) {
            if v.trim().is_empty() {
                continue;
            }
            return match parse_filter(&v) {
                Ok(f) => (f, Ok(Some(var))),
                Err(e) => (
                    EnvFilter::new(default_level),
                    Err(format!("${var}: {e}; logging from {default_level} up")),
                ),
            };
        }
    }
    (EnvFilter::new(default_level), Ok(None))
}

/// Whether stderr is the journal's stream: `$JOURNAL_STREAM` is `DEVICE:INODE` and stderr's
/// file has that device and inode (systemd's documented test).
pub fn stderr_is_journal() -> bool {
    use std::os::fd::AsFd;
    use std::os::unix::fs::MetadataExt;
    let Some(v) = std::env::var_os("JOURNAL_STREAM") else {
        return false;
    };
    let Some((dev, ino)) = v.to_str().and_then(|s| s.split_once(':')) else {
        return false;
    };
    let (Ok(dev), Ok(ino)) = (dev.parse::<u64>(), ino.parse::<u64>()) else {
        return false;
    };
    let Ok(fd) = io::stderr().as_fd().try_clone_to_owned() else {
        return false;
    };
    match std::fs::File::from(fd).metadata() {
        Ok(m) => m.dev() == dev && m.ino() == ino,
        Err(_) => false,
    }
}

/// Installs the daemon's log subscriber: to journald with priorities ([`LogTarget`]), else to
/// stderr as `LEVEL target: message` (the daemon's own events have the target `identifier`),
/// from `default_level` up, or as [`LOG_ENV`] filters; [`Logging::set_config_filter`] then
/// applies the config's level unless the environment set one. Problems (a refused
/// `$SELFSENSE_LOG`, an unreachable journal) are logged once it is installed. Not for the RT
/// thread: it hands its events to the other threads, which log them.
pub fn init_daemon_logging(target: LogTarget, identifier: &str, default_level: &str) -> Logging {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let (filter, env) = env_filter(default_level);
    let (filter, handle) = reload::Layer::new(filter);
    let want_journal = match target {
        LogTarget::Auto => stderr_is_journal(),
        LogTarget::Journald => true,
        LogTarget::Stderr => false,
    };
    let (journal, journal_error) = if want_journal {
        match tracing_journald::layer() {
            Ok(l) => (Some(l.with_syslog_identifier(identifier.to_owned())), None),
            Err(e) => (None, Some(e)),
        }
    } else {
        (None, None)
    };
    let stderr = journal.is_none().then(|| {
        tracing_subscriber::fmt::layer()
            .with_writer(io::stderr)
            .without_time()
            .with_target(true)
            .with_ansi(false)
    });
    let journald = journal.is_some();
    let installed = tracing_subscriber::registry()
        .with(filter)
        .with(journal)
        .with(stderr)
        .try_init()
        .is_ok();
    if let Some(e) = journal_error {
        tracing::warn!(
            target: "selfsense_manual",
            "the journal cannot be reached ({e}): logging to stderr"
        );
    }
    let env = match env {
        Ok(v) => v,
        Err(e) => {
            tracing::warn!(target: "selfsense_manual", "{e}");
            None
        }
    };
    Logging {
        handle: installed.then_some(handle),
        env,
        journald,
    }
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
