//! The daemon's log: to journald with priorities when its stderr is the journal's stream
//! (`$JOURNAL_STREAM`, as under systemd), to stderr otherwise; the level from
//! `$SELFSENSE_LOG` / `$RUST_LOG`, else `daemon.log_level`.
//!
//! No journald runs on the test machine (`systemctl` says offline), so the test binds the
//! journal's socket itself, `/run/systemd/journal/socket`, and reads the datagrams the real
//! daemon sends there: the journal's native protocol, the real wire format.

mod common;

use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::time::Duration;

use common::{serial, Daemon, Opts};
use nix::sys::signal::Signal;

const JOURNAL_DIR: &str = "/run/systemd/journal";
const JOURNAL_SOCKET: &str = "/run/systemd/journal/socket";

/// One journal entry: its fields in the order sent.
type Entry = Vec<(String, Vec<u8>)>;

/// Parses a native-protocol datagram: `KEY=value\n`, or `KEY\n`, a little-endian u64 length,
/// the value's bytes and `\n` for a value that holds a newline.
fn parse_entry(mut b: &[u8]) -> Entry {
    let mut fields = Vec::new();
    while !b.is_empty() {
        let nl = b
            .iter()
            .position(|&c| c == b'\n')
            .expect("a field ends with a newline");
        let line = &b[..nl];
        if let Some(eq) = line.iter().position(|&c| c == b'=') {
            fields.push((
                String::from_utf8_lossy(&line[..eq]).into_owned(),
                line[eq + 1..].to_vec(),
            ));
            b = &b[nl + 1..];
        } else {
            let key = String::from_utf8_lossy(line).into_owned();
            let rest = &b[nl + 1..];
            let len = u64::from_le_bytes(rest[..8].try_into().unwrap()) as usize;
            fields.push((key, rest[8..8 + len].to_vec()));
            assert_eq!(rest[8 + len], b'\n', "a binary field ends with a newline");
            b = &rest[8 + len + 1..];
        }
    }
    fields
}

fn field<'a>(e: &'a Entry, key: &str) -> Option<String> {
    e.iter()
        .find(|(k, _)| k == key)
        .map(|(_, v): &'a (String, Vec<u8>)| String::from_utf8_lossy(v).into_owned())
}

/// The journal's socket, bound by the test; removed (with the directory, if the test made
/// it) when dropped.
struct FakeJournal {
    sock: UnixDatagram,
    made_dir: bool,
}

impl FakeJournal {
    /// None (the test then says why it did not run) when a journal runs here or the socket
    /// cannot be made (not root).
    fn bind() -> Option<FakeJournal> {
        if Path::new(JOURNAL_SOCKET).exists() {
            eprintln!("{JOURNAL_SOCKET} exists (a journald runs here): not binding it");
            return None;
        }
        let made_dir = !Path::new(JOURNAL_DIR).exists();
        if let Err(e) = std::fs::create_dir_all(JOURNAL_DIR) {
            eprintln!("cannot create {JOURNAL_DIR}: {e}");
            return None;
        }
        match UnixDatagram::bind(JOURNAL_SOCKET) {
            Ok(sock) => {
                sock.set_read_timeout(Some(Duration::from_secs(60)))
                    .unwrap();
                Some(FakeJournal { sock, made_dir })
            }
            Err(e) => {
                eprintln!("cannot bind {JOURNAL_SOCKET}: {e}");
                if made_dir {
                    let _ = std::fs::remove_dir(JOURNAL_DIR);
                }
                None
            }
        }
    }

    /// Reads entries until one satisfies `stop`; returns them all.
    fn read_until(&self, entries: &mut Vec<Entry>, stop: impl Fn(&Entry) -> bool) {
        let mut buf = vec![0u8; 1 << 16];
        loop {
            let n = self
                .sock
                .recv(&mut buf)
                .expect("a journal datagram within 60 s");
            if n == 0 {
                // The crate's probe when it connects.
                continue;
            }
            let e = parse_entry(&buf[..n]);
            let done = stop(&e);
            entries.push(e);
            if done {
                return;
            }
        }
    }
}

impl Drop for FakeJournal {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(JOURNAL_SOCKET);
        if self.made_dir {
            let _ = std::fs::remove_dir(JOURNAL_DIR);
        }
    }
}

fn message(e: &Entry) -> String {
    field(e, "MESSAGE").unwrap_or_default()
}

/// Issue 14: under systemd the daemon logs to journald with priorities: info at 5, the
/// ignored terminal stop at warning (4), the fault at error (3), each with the identifier
/// `selfsensed`; nothing goes to stderr, which the journal would take a second time.
#[test]
fn issue14_under_systemd_the_log_goes_to_journald_with_priorities() {
    let _machine = serial();
    let Some(journal) = FakeJournal::bind() else {
        eprintln!("skipped: the journal's socket cannot be bound here");
        return;
    };
    let d = Daemon::start(Opts {
        journal_stream: true,
        overrun_limit: 5,
        daemon: "debug_commands = true\n".into(),
        ..Opts::default()
    });
    let mut entries = Vec::new();
    journal.read_until(&mut entries, |e| message(e).starts_with("ready: listening"));
    d.signal(Signal::SIGTSTP);
    journal.read_until(&mut entries, |e| message(e).starts_with("SIGTSTP ignored"));
    d.ok(&["debug", "delay", "80us"]);
    journal.read_until(&mut entries, |e| message(e).starts_with("FAULT: "));
    let prio = |prefix: &str| -> Vec<String> {
        entries
            .iter()
            .filter(|e| message(e).starts_with(prefix))
            .map(|e| field(e, "PRIORITY").unwrap_or_default())
            .collect()
    };
    assert_eq!(prio("ready: listening"), ["5"], "{entries:?}");
    assert_eq!(prio("SIGTSTP ignored"), ["4"], "{entries:?}");
    assert_eq!(prio("FAULT: 5 consecutive overruns"), ["3"], "{entries:?}");
    for e in &entries {
        assert_eq!(
            field(e, "SYSLOG_IDENTIFIER").as_deref(),
            Some("selfsensed"),
            "{e:?}"
        );
    }
    let fault = entries.last().unwrap();
    assert_eq!(field(fault, "TARGET").as_deref(), Some("selfsensed"));
    assert!(
        !d.log().contains("FAULT") && !d.log().contains("ready: listening"),
        "the journal's entries went to stderr too:\n{}",
        d.log()
    );
}

/// A stderr that is not the journal's stream (`$JOURNAL_STREAM` inherited, stderr
/// redirected) keeps the log on stderr, as `LEVEL selfsensed: message`.
#[test]
fn issue14_a_redirected_stderr_keeps_the_log() {
    let _machine = serial();
    let mut d = Daemon::start(Opts {
        env: vec![("JOURNAL_STREAM".into(), "1:1".into())],
        ..Opts::default()
    });
    d.signal(Signal::SIGTSTP);
    d.wait_status("the warning in the log", |_| {
        d.log().contains(" WARN selfsensed: SIGTSTP ignored")
    });
    assert!(
        d.log().contains(" INFO selfsensed: ready: listening on "),
        "{}",
        d.log()
    );
    d.shutdown();
}

/// The level filter: `daemon.log_level = "warn"` drops the info lines; `$SELFSENSE_LOG`
/// wins over the config; a bad filter in the config is a config error naming the key.
#[test]
fn issue14_the_level_comes_from_the_config_and_the_environment() {
    let _machine = serial();
    let mut d = Daemon::start(Opts {
        daemon: "log_level = \"warn\"\n".into(),
        ..Opts::default()
    });
    d.signal(Signal::SIGTSTP);
    d.wait_status("the warning in the log", |_| {
        d.log().contains("WARN selfsensed: SIGTSTP ignored")
    });
    assert!(!d.log().contains("INFO"), "{}", d.log());
    d.shutdown();

    let mut d = Daemon::start(Opts {
        daemon: "log_level = \"warn\"\n".into(),
        env: vec![("SELFSENSE_LOG".into(), "info".into())],
        ..Opts::default()
    });
    assert!(
        d.log().contains("INFO selfsensed: ready: listening"),
        "{}",
        d.log()
    );
    d.shutdown();

    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("selfsensed.toml");
    std::fs::write(
        &cfg,
        format!(
            "[daemon]\nlog_level = \"loud\"\n[backend]\nkind = \"sim\"\n[[channel]]\nmodel = {:?}\n",
            common::model()
        ),
    )
    .unwrap();
    let out = std::process::Command::new(common::selfsensed())
        .args(["--check", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("daemon.log_level") && err.contains("'loud'"),
        "{err}"
    );
}
