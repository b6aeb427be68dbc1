//! Runs installed systemd units without systemd as PID 1, the way systemd
//! would start them, so that the deployment can be tested on a machine (or
//! in CI) where booting systemd is not an option.
//!
//! From each unit it takes `ExecStart=` and applies, in that order around the
//! command: `Limit*=` through `prlimit`, `CPUAffinity=` through `taskset`,
//! `CPUScheduling*=` through `chrt`, and `User=`/`Group=`,
//! `AmbientCapabilities=`, `CapabilityBoundingSet=` and `NoNewPrivileges=`
//! through `setpriv`. It also sets `WorkingDirectory=`, `Environment=`,
//! `EnvironmentFile=` (its values replace `${NAME}` in `ExecStart=`) and
//! `UMask=`, creates `StateDirectory=` and `RuntimeDirectory=` owned by the
//! user, speaks the notify protocol (`Type=notify`: READY, STATUS and the
//! watchdog of `WatchdogSec=`, whose expiry kills with SIGABRT) and applies
//! `Restart=`, `RestartSec=` and `RestartPreventExitStatus=`.
//!
//! The sandboxing keys (`ProtectSystem=`, `SystemCallFilter=`, ...) are not
//! emulated: they are listed in [`Unit::not_emulated`], and scored by
//! `systemd-analyze security --offline=true` instead.
//!
//! Paths: the units are staged under a root (`DESTDIR`; `/` for a real
//! install). An absolute path in `ExecStart=` or `WorkingDirectory=` whose
//! parent exists under the root is taken from the root. `StateDirectory=`
//! and `RuntimeDirectory=` are created under the root (`<root>/var/lib/<name>`,
//! `<root>/run/<name>`), so a staged test never touches a deployed loop's
//! `/run/puma-ilc`; point the staged iceoryx2 configuration there.
//!
//! It is test infrastructure, not part of the product: the deployment tests
//! use the library, and `deploy/debian/check-installed.sh` the `unit-run`
//! binary.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

use std::collections::BTreeMap;
use std::os::unix::net::UnixDatagram;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A unit file that cannot be run.
#[derive(Debug, thiserror::Error)]
pub enum UnitError {
    /// The file cannot be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The unit file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A key has a value the runner does not understand.
    #[error("{unit}: {key}={value}: {rule}")]
    Value {
        /// The unit.
        unit: String,
        /// The key.
        key: String,
        /// Its value.
        value: String,
        /// What was expected.
        rule: String,
    },
    /// Starting or supervising a process failed.
    #[error("{unit}: {what}: {source}")]
    Io {
        /// The unit.
        unit: String,
        /// What was being done.
        what: String,
        /// The OS error.
        source: std::io::Error,
    },
}

/// `Restart=`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Restart {
    /// `no`.
    No,
    /// `on-failure`: a non-zero exit, a signal, or a watchdog timeout.
    OnFailure,
    /// `always`.
    Always,
}

/// The parts of a `[Service]` section the runner applies.
#[derive(Debug, Clone)]
pub struct Unit {
    /// File name (`puma-ilc-plant.service`).
    pub name: String,
    /// `ExecStart=`, split into words.
    pub exec_start: Vec<String>,
    /// `Type=notify`.
    pub notify: bool,
    /// `User=` and `Group=`.
    pub user: Option<String>,
    /// `Group=`.
    pub group: Option<String>,
    /// `AmbientCapabilities=` (lower case, without `cap_`).
    pub ambient_caps: Vec<String>,
    /// `CapabilityBoundingSet=` (same form).
    pub bounding_caps: Option<Vec<String>>,
    /// `NoNewPrivileges=yes`.
    pub no_new_privileges: bool,
    /// `CPUAffinity=`.
    pub cpu_affinity: Option<String>,
    /// `CPUSchedulingPolicy=` and `CPUSchedulingPriority=`.
    pub scheduling: Option<(String, i32)>,
    /// `LimitRTPRIO=`, `LimitMEMLOCK=`, ...: (prlimit option, value).
    pub limits: Vec<(String, String)>,
    /// `WorkingDirectory=`.
    pub working_directory: Option<String>,
    /// `Environment=`.
    pub environment: Vec<(String, String)>,
    /// `EnvironmentFile=`: each path, and whether it may be missing (`-`).
    pub environment_files: Vec<(String, bool)>,
    /// `UMask=`.
    pub umask: Option<u32>,
    /// `StateDirectory=`.
    pub state_directories: Vec<String>,
    /// `RuntimeDirectory=`.
    pub runtime_directories: Vec<String>,
    /// `WatchdogSec=`.
    pub watchdog: Option<Duration>,
    /// `Restart=`.
    pub restart: Restart,
    /// `RestartSec=`.
    pub restart_sec: Duration,
    /// `RestartPreventExitStatus=`.
    pub restart_prevent: Vec<i32>,
    /// `[Service]` keys that are read but not emulated (sandboxing).
    pub not_emulated: Vec<String>,
}

/// Parses `5s`, `500ms`, `1min`, or a plain number of seconds.
fn parse_seconds(v: &str) -> Option<Duration> {
    let v = v.trim();
    let (num, scale) = if let Some(n) = v.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = v.strip_suffix("min") {
        (n, 60.0)
    } else if let Some(n) = v.strip_suffix('s') {
        (n, 1.0)
    } else {
        (v, 1.0)
    };
    num.trim()
        .parse::<f64>()
        .ok()
        .map(|x| Duration::from_secs_f64(x * scale))
}

impl Unit {
    /// Reads and parses a unit file.
    pub fn load(path: &Path) -> Result<Unit, UnitError> {
        let text = std::fs::read_to_string(path).map_err(|source| UnitError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        Unit::parse(&name, &text)
    }

    /// Parses the `[Service]` section of a unit.
    pub fn parse(name: &str, text: &str) -> Result<Unit, UnitError> {
        let mut u = Unit {
            name: name.to_string(),
            exec_start: Vec::new(),
            notify: false,
            user: None,
            group: None,
            ambient_caps: Vec::new(),
            bounding_caps: None,
            no_new_privileges: false,
            cpu_affinity: None,
            scheduling: None,
            limits: Vec::new(),
            working_directory: None,
            environment: Vec::new(),
            environment_files: Vec::new(),
            umask: None,
            state_directories: Vec::new(),
            runtime_directories: Vec::new(),
            watchdog: None,
            restart: Restart::No,
            restart_sec: Duration::from_millis(100),
            restart_prevent: Vec::new(),
            not_emulated: Vec::new(),
        };
        let mut section = String::new();
        let (mut policy, mut priority) = (None, 0);
        for line in text.lines().map(str::trim) {
            if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
                continue;
            }
            if line.starts_with('[') {
                section = line.to_string();
                continue;
            }
            let Some((key, value)) = line.split_once('=') else {
                continue;
            };
            if section == "[Service]" {
                let (key, value) = (key.trim(), value.trim());
                if let Some(p) = u.apply(key, value)? {
                    policy = Some(p);
                }
                if key == "CPUSchedulingPriority" {
                    priority = u.int(key, value)?;
                }
            }
        }
        u.scheduling = policy.map(|p| (p, priority));
        if u.exec_start.is_empty() {
            return Err(u.bad("ExecStart", "", "a command is required"));
        }
        Ok(u)
    }

    fn bad(&self, key: &str, value: &str, rule: &str) -> UnitError {
        UnitError::Value {
            unit: self.name.clone(),
            key: key.into(),
            value: value.into(),
            rule: rule.into(),
        }
    }

    fn int(&self, key: &str, value: &str) -> Result<i32, UnitError> {
        value
            .parse()
            .map_err(|_| self.bad(key, value, "expected an integer"))
    }

    fn caps(value: &str) -> Vec<String> {
        value
            .split_whitespace()
            .map(|c| {
                c.to_ascii_lowercase()
                    .trim_start_matches("cap_")
                    .to_string()
            })
            .collect()
    }

    /// Applies one `[Service]` key; returns a scheduling policy when it is one.
    fn apply(&mut self, key: &str, value: &str) -> Result<Option<String>, UnitError> {
        if self.apply_lifecycle(key, value)? {
            return Ok(None);
        }
        let words = || value.split_whitespace().map(String::from);
        match key {
            "ExecStart" => self.exec_start = words().collect(),
            "User" => self.user = Some(value.into()),
            "Group" => self.group = Some(value.into()),
            "AmbientCapabilities" => self.ambient_caps.extend(Self::caps(value)),
            "CapabilityBoundingSet" => self.bounding_caps = Some(Self::caps(value)),
            "NoNewPrivileges" => self.no_new_privileges = value == "yes" || value == "true",
            "CPUAffinity" => {
                self.cpu_affinity = Some(value.split_whitespace().collect::<Vec<_>>().join(","))
            }
            "CPUSchedulingPolicy" => return Ok(Some(value.to_string())),
            "CPUSchedulingPriority" => {}
            "WorkingDirectory" => self.working_directory = Some(value.into()),
            "Environment" => {
                for w in words() {
                    if let Some((k, v)) = w.split_once('=') {
                        self.environment
                            .push((k.into(), v.trim_matches('"').into()));
                    }
                }
            }
            "EnvironmentFile" => {
                let optional = value.starts_with('-');
                self.environment_files
                    .push((value.trim_start_matches('-').to_string(), optional));
            }
            "UMask" => {
                self.umask = Some(
                    u32::from_str_radix(value, 8)
                        .map_err(|_| self.bad(key, value, "expected an octal mode"))?,
                )
            }
            "StateDirectory" => self.state_directories.extend(words()),
            "RuntimeDirectory" => self.runtime_directories.extend(words()),
            k if k.starts_with("Limit") => {
                let opt = k.trim_start_matches("Limit").to_ascii_lowercase();
                self.limits.push((opt, value.to_string()));
            }
            "NotifyAccess" | "RuntimeDirectoryPreserve" | "RemoveIPC" => {}
            other => self.not_emulated.push(other.to_string()),
        }
        Ok(None)
    }

    /// The keys of start-up and supervision (`Type=`, the watchdog,
    /// `Restart*=`); false when `key` is not one of them.
    fn apply_lifecycle(&mut self, key: &str, value: &str) -> Result<bool, UnitError> {
        match key {
            "Type" => self.notify = value == "notify",
            "WatchdogSec" => {
                self.watchdog = Some(
                    parse_seconds(value)
                        .ok_or_else(|| self.bad(key, value, "expected a duration"))?,
                )
            }
            "Restart" => {
                self.restart = match value {
                    "no" => Restart::No,
                    "on-failure" => Restart::OnFailure,
                    "always" => Restart::Always,
                    _ => {
                        return Err(self.bad(key, value, "the runner knows no, on-failure, always"))
                    }
                }
            }
            "RestartSec" => {
                self.restart_sec = parse_seconds(value)
                    .ok_or_else(|| self.bad(key, value, "expected a duration"))?
            }
            "RestartPreventExitStatus" => {
                for w in value.split_whitespace() {
                    let code = self.int(key, w)?;
                    self.restart_prevent.push(code);
                }
            }
            _ => return Ok(false),
        }
        Ok(true)
    }

    /// The command systemd would run, wrapped in prlimit, taskset, chrt and
    /// setpriv; `root` maps staged paths. Limits this process may not raise
    /// (no CAP_SYS_RESOURCE, as in some containers) are capped at the current
    /// hard limit, with a note; systemd as PID 1 would grant them.
    pub fn command(&self, root: &Path) -> (Command, Vec<String>) {
        let mut argv: Vec<String> = Vec::new();
        let mut notes = Vec::new();
        if !self.limits.is_empty() {
            argv.push("prlimit".into());
            for (opt, value) in &self.limits {
                let (v, note) = feasible_limit(opt, value);
                argv.push(format!("--{opt}={v}:{v}"));
                notes.extend(note.map(|n| format!("{}: {n}", self.name)));
            }
            argv.push("--".into());
        }
        if let Some(cpus) = &self.cpu_affinity {
            argv.extend(["taskset".into(), "-c".into(), cpus.clone()]);
        }
        if let Some((policy, prio)) = &self.scheduling {
            argv.extend(["chrt".into(), format!("--{policy}"), prio.to_string()]);
        }
        if self.user.is_some() || !self.ambient_caps.is_empty() || self.no_new_privileges {
            argv.push("setpriv".into());
            if let Some(u) = &self.user {
                argv.push(format!("--reuid={u}"));
                argv.push(format!("--regid={}", self.group.as_deref().unwrap_or(u)));
                argv.push("--init-groups".into());
            }
            if !self.ambient_caps.is_empty() {
                let caps: Vec<String> = self.ambient_caps.iter().map(|c| format!("+{c}")).collect();
                argv.push(format!("--inh-caps={}", caps.join(",")));
                argv.push(format!("--ambient-caps={}", caps.join(",")));
            }
            if let Some(b) = &self.bounding_caps {
                let keep: Vec<String> = b.iter().map(|c| format!(",+{c}")).collect();
                argv.push(format!("--bounding-set=-all{}", keep.concat()));
            }
            if self.no_new_privileges {
                argv.push("--no-new-privs".into());
            }
            argv.push("--".into());
        }
        let (environment, missing) = self.environment_at(root);
        notes.extend(missing);
        let expand = |a: &String| map_path(root, &expand_braced(a, &environment));
        argv.extend(self.exec_start.iter().map(expand));
        let mut cmd = Command::new(&argv[0]);
        cmd.args(&argv[1..]);
        if let Some(w) = &self.working_directory {
            cmd.current_dir(map_path(root, w));
        }
        for (k, v) in &environment {
            cmd.env(k, v);
        }
        if let Some(mask) = self.umask {
            loop_platform::sys::umask_in_child(&mut cmd, mask);
        }
        (cmd, notes)
    }
}

impl Unit {
    /// `Environment=`, then each `EnvironmentFile=` (read under `root`)
    /// over it, as systemd reads them at each start; and a note for each
    /// file that is missing though not marked `-` (systemd would not start
    /// the unit).
    pub fn environment_at(&self, root: &Path) -> (Vec<(String, String)>, Vec<String>) {
        let mut env = self.environment.clone();
        let mut notes = Vec::new();
        for (file, optional) in &self.environment_files {
            match std::fs::read_to_string(map_path(root, file)) {
                Ok(text) => {
                    for (k, v) in parse_environment_file(&text) {
                        env.retain(|(old, _)| *old != k);
                        env.push((k, v));
                    }
                }
                Err(_) if *optional => {}
                Err(e) => notes.push(format!(
                    "{}: EnvironmentFile={file}: {e} (systemd would not start this unit)",
                    self.name
                )),
            }
        }
        (env, notes)
    }
}

/// The `KEY=VALUE` lines of an environment file (`#` comments, blank
/// lines, and one pair of quotes around a value are dropped).
pub fn parse_environment_file(text: &str) -> Vec<(String, String)> {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#') && !l.starts_with(';'))
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| {
            let v = v.trim();
            let unquoted = v
                .strip_prefix('"')
                .and_then(|v| v.strip_suffix('"'))
                .or_else(|| v.strip_prefix('\'').and_then(|v| v.strip_suffix('\'')));
            (k.trim().to_string(), unquoted.unwrap_or(v).to_string())
        })
        .collect()
}

/// `word` with each `${NAME}` replaced by its value in `env` (empty when
/// unset, as systemd does).
pub fn expand_braced(word: &str, env: &[(String, String)]) -> String {
    let mut out = String::new();
    let mut rest = word;
    while let Some(at) = rest.find("${") {
        let Some(end) = rest[at..].find('}') else {
            break;
        };
        out.push_str(&rest[..at]);
        let name = &rest[at + 2..at + end];
        if let Some((_, v)) = env.iter().rev().find(|(k, _)| k == name) {
            out.push_str(v);
        }
        rest = &rest[at + end + 1..];
    }
    out.push_str(rest);
    out
}

/// The value of `Limit<opt>=value` this process can hand on: `value` when
/// it is within the current hard limit or the limit can be raised (tried on
/// this process), else the hard limit and a note saying so.
fn feasible_limit(opt: &str, value: &str) -> (String, Option<String>) {
    use rustix::process::{getrlimit, setrlimit, Resource, Rlimit};
    let resource = match opt {
        "rtprio" => Resource::Rtprio,
        "memlock" => Resource::Memlock,
        "nofile" => Resource::Nofile,
        "core" => Resource::Core,
        _ => return (unlimited(value), None),
    };
    // None is RLIM_INFINITY.
    let want = match value {
        "infinity" => None,
        v => match v.parse::<u64>() {
            Ok(n) => Some(n),
            Err(_) => return (unlimited(value), None),
        },
    };
    let cur = getrlimit(resource);
    let Some(hard) = cur.maximum else {
        return (unlimited(value), None);
    };
    if want.is_some_and(|w| w <= hard) {
        return (unlimited(value), None);
    }
    let raised = Rlimit {
        current: cur.current,
        maximum: want,
    };
    if setrlimit(resource, raised).is_ok() {
        return (unlimited(value), None);
    }
    (
        hard.to_string(),
        Some(format!(
            "Limit{}={value} capped at this machine's hard limit {hard} (the runner lacks CAP_SYS_RESOURCE; systemd would raise it)",
            opt.to_ascii_uppercase()
        )),
    )
}

fn unlimited(value: &str) -> String {
    if value == "infinity" {
        "unlimited".into()
    } else {
        value.to_string()
    }
}

/// `root` + `arg` when `arg` is an absolute path whose parent exists under
/// `root` (a staged file), else `arg`.
pub fn map_path(root: &Path, arg: &str) -> String {
    if let Some(rel) = arg.strip_prefix('/') {
        let staged = root.join(rel);
        if staged.parent().is_some_and(Path::exists) {
            return staged.display().to_string();
        }
    }
    arg.to_string()
}

/// What happened to a unit, in time order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum EventKind {
    /// Its process started (pid).
    Started(u32),
    /// It sent READY=1.
    Ready,
    /// It sent WATCHDOG=1.
    Watchdog,
    /// It sent STATUS=.
    Status(String),
    /// Its watchdog expired: killed with SIGABRT.
    WatchdogExpired,
    /// Its process ended: exit code, or the signal that killed it.
    Exited {
        /// Exit code.
        code: Option<i32>,
        /// Killing signal.
        signal: Option<i32>,
    },
    /// It will be restarted (Restart=).
    Restarting,
}

/// One event.
#[derive(Debug, Clone)]
pub struct Event {
    /// Since the runner started.
    pub at: Duration,
    /// The unit.
    pub unit: String,
    /// What.
    pub kind: EventKind,
}

struct Running {
    unit: Unit,
    socket: UnixDatagram,
    socket_path: PathBuf,
    child: Option<Child>,
    last_ping: Instant,
    restart_at: Option<Instant>,
    starts: u32,
}

/// Supervises a set of units like systemd would (started in the order
/// given; each `Type=notify` unit must be READY before the next starts).
pub struct UnitRunner {
    root: PathBuf,
    journal: PathBuf,
    units: Vec<Running>,
    started: Instant,
    /// Every event so far.
    pub events: Vec<Event>,
    /// What could not be applied as systemd would (see [`Unit::command`]).
    pub notes: Vec<String>,
}

/// How long a `Type=notify` unit may take to send READY=1.
const START_TIMEOUT: Duration = Duration::from_secs(60);
/// How long a stopped unit gets before SIGKILL (systemd: TimeoutStopSec).
const STOP_TIMEOUT: Duration = Duration::from_secs(20);

impl UnitRunner {
    /// Prepares `units` (file names in `unit_dir`) staged under `root`; the
    /// output of each goes to `<journal>/<unit>.log`.
    pub fn new(
        root: &Path,
        unit_dir: &Path,
        units: &[&str],
        journal: &Path,
    ) -> Result<Self, UnitError> {
        std::fs::create_dir_all(journal).map_err(|source| UnitError::Io {
            unit: String::new(),
            what: format!("creating {}", journal.display()),
            source,
        })?;
        let mut out = Vec::new();
        for name in units {
            let unit = Unit::load(&unit_dir.join(name))?;
            let io = |what: &str| {
                let (unit, what) = (name.to_string(), what.to_string());
                move |source| UnitError::Io { unit, what, source }
            };
            let socket_path = journal.join(format!("{name}.notify"));
            let _ = std::fs::remove_file(&socket_path);
            let socket =
                UnixDatagram::bind(&socket_path).map_err(io("binding the notify socket"))?;
            socket.set_nonblocking(true).map_err(io("notify socket"))?;
            // The service user must be able to send to it.
            let _ = std::fs::set_permissions(
                &socket_path,
                std::os::unix::fs::PermissionsExt::from_mode(0o777),
            );
            out.push(Running {
                unit,
                socket,
                socket_path,
                child: None,
                last_ping: Instant::now(),
                restart_at: None,
                starts: 0,
            });
        }
        Ok(UnitRunner {
            root: root.to_path_buf(),
            journal: journal.to_path_buf(),
            units: out,
            started: Instant::now(),
            events: Vec::new(),
            notes: Vec::new(),
        })
    }

    fn event(&mut self, unit: &str, kind: EventKind) {
        self.events.push(Event {
            at: self.started.elapsed(),
            unit: unit.to_string(),
            kind,
        });
    }

    /// Starts every unit in order, waiting for READY of each notify unit.
    pub fn start(&mut self) -> Result<(), UnitError> {
        for i in 0..self.units.len() {
            self.spawn(i)?;
            if self.units[i].unit.notify {
                let name = self.units[i].unit.name.clone();
                let t = Instant::now();
                while !self.has(&name, |k| *k == EventKind::Ready) {
                    self.pump()?;
                    if t.elapsed() > START_TIMEOUT || self.units[i].child.is_none() {
                        return Err(UnitError::Io {
                            unit: name,
                            what: "waiting for READY=1".into(),
                            source: std::io::Error::from(std::io::ErrorKind::TimedOut),
                        });
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        }
        Ok(())
    }

    fn directories(&self, u: &Unit) -> Result<Vec<PathBuf>, UnitError> {
        let mut dirs: Vec<PathBuf> = u
            .state_directories
            .iter()
            .map(|d| self.root.join("var/lib").join(d))
            .collect();
        dirs.extend(
            u.runtime_directories
                .iter()
                .map(|d| self.root.join("run").join(d)),
        );
        Ok(dirs)
    }

    fn spawn(&mut self, i: usize) -> Result<(), UnitError> {
        let u = self.units[i].unit.clone();
        let io = |what: String| {
            let unit = u.name.clone();
            move |source| UnitError::Io { unit, what, source }
        };
        for d in self.directories(&u)? {
            std::fs::create_dir_all(&d).map_err(io(format!("creating {}", d.display())))?;
            if let Some(user) = &u.user {
                let st = Command::new("chown")
                    .arg(format!("{user}:{}", u.group.as_deref().unwrap_or(user)))
                    .arg(&d)
                    .status()
                    .map_err(io("chown".into()))?;
                if !st.success() {
                    return Err(io(format!("chown {user} {}", d.display()))(
                        std::io::Error::other("failed"),
                    ));
                }
            }
        }
        let log_path = self.journal.join(format!("{}.log", u.name));
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .map_err(io(format!("opening {}", log_path.display())))?;
        let err = log.try_clone().map_err(io("log".into()))?;
        let (mut cmd, notes) = u.command(&self.root);
        for n in notes {
            if !self.notes.contains(&n) {
                self.notes.push(n);
            }
        }
        cmd.stdin(Stdio::null()).stdout(log).stderr(err);
        if u.notify {
            cmd.env("NOTIFY_SOCKET", &self.units[i].socket_path);
        }
        if let Some(w) = u.watchdog {
            cmd.env("WATCHDOG_USEC", w.as_micros().to_string());
        }
        let child = loop_platform::sys::die_with_parent(&mut cmd)
            .spawn()
            .map_err(io("starting ExecStart".into()))?;
        let pid = child.id();
        let r = &mut self.units[i];
        r.child = Some(child);
        r.last_ping = Instant::now();
        r.restart_at = None;
        r.starts += 1;
        self.event(&u.name, EventKind::Started(pid));
        Ok(())
    }

    /// True when `unit` has an event matching `f`.
    pub fn has(&self, unit: &str, f: impl Fn(&EventKind) -> bool) -> bool {
        self.events.iter().any(|e| e.unit == unit && f(&e.kind))
    }

    /// How often `unit` was started.
    pub fn starts(&self, unit: &str) -> u32 {
        self.units
            .iter()
            .find(|r| r.unit.name == unit)
            .map_or(0, |r| r.starts)
    }

    /// True while `unit` has a live process.
    pub fn is_running(&self, unit: &str) -> bool {
        self.units
            .iter()
            .any(|r| r.unit.name == unit && r.child.is_some())
    }

    /// The pid of `unit`'s process, if it runs.
    pub fn pid(&self, unit: &str) -> Option<u32> {
        self.units
            .iter()
            .find(|r| r.unit.name == unit)
            .and_then(|r| r.child.as_ref().map(Child::id))
    }

    /// Reads notify messages, reaps exits, enforces watchdogs, restarts.
    pub fn pump(&mut self) -> Result<(), UnitError> {
        for i in 0..self.units.len() {
            self.read_notify(i);
            self.check_watchdog(i);
            self.reap(i)?;
        }
        Ok(())
    }

    /// The notify messages of unit `i`, as events.
    fn read_notify(&mut self, i: usize) {
        let mut buf = [0u8; 4096];
        let name = self.units[i].unit.name.clone();
        while let Ok(n) = self.units[i].socket.recv(&mut buf) {
            let msg = String::from_utf8_lossy(&buf[..n]).into_owned();
            for line in msg.lines() {
                let kind = match line {
                    "READY=1" => EventKind::Ready,
                    "WATCHDOG=1" => {
                        self.units[i].last_ping = Instant::now();
                        EventKind::Watchdog
                    }
                    l => match l.strip_prefix("STATUS=") {
                        Some(s) => EventKind::Status(s.to_string()),
                        None => continue,
                    },
                };
                self.event(&name, kind);
            }
        }
    }

    /// `WatchdogSec=` without a ping: SIGABRT, as systemd sends.
    fn check_watchdog(&mut self, i: usize) {
        let r = &mut self.units[i];
        if let (Some(w), Some(child)) = (r.unit.watchdog, r.child.as_ref()) {
            if r.last_ping.elapsed() > w {
                let _ = loop_platform::sys::send_signal(child.id(), libc::SIGABRT);
                r.last_ping = Instant::now();
                let name = r.unit.name.clone();
                self.event(&name, EventKind::WatchdogExpired);
            }
        }
    }

    /// Reaps unit `i`'s exit and applies `Restart=`; starts a due restart.
    fn reap(&mut self, i: usize) -> Result<(), UnitError> {
        let r = &mut self.units[i];
        let status = match r.child.as_mut().map(Child::try_wait) {
            Some(Ok(Some(st))) => st,
            _ => {
                if r.child.is_none() && r.restart_at.is_some_and(|t| Instant::now() >= t) {
                    self.spawn(i)?;
                }
                return Ok(());
            }
        };
        r.child = None;
        let (code, signal) = (status.code(), status.signal());
        let failed = signal.is_some() || code != Some(0);
        let prevented = code.is_some_and(|c| r.unit.restart_prevent.contains(&c));
        let restart = !prevented
            && match r.unit.restart {
                Restart::No => false,
                Restart::OnFailure => failed,
                Restart::Always => true,
            };
        if restart {
            r.restart_at = Some(Instant::now() + r.unit.restart_sec);
        }
        let name = r.unit.name.clone();
        self.event(&name, EventKind::Exited { code, signal });
        if restart {
            self.event(&name, EventKind::Restarting);
        }
        Ok(())
    }

    /// Pumps until `done` holds or `timeout` passes; false on timeout.
    pub fn run_until(
        &mut self,
        timeout: Duration,
        done: impl Fn(&UnitRunner) -> bool,
    ) -> Result<bool, UnitError> {
        let t = Instant::now();
        while t.elapsed() < timeout {
            self.pump()?;
            if done(self) {
                return Ok(true);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(false)
    }

    /// Sends `signal` to `unit`'s process.
    pub fn kill(&self, unit: &str, signal: i32) {
        if let Some(pid) = self.pid(unit) {
            let _ = loop_platform::sys::send_signal(pid, signal);
        }
    }

    /// Stops every unit (SIGTERM, in reverse order; SIGKILL after 20 s) and
    /// cancels pending restarts.
    pub fn stop(&mut self) -> Result<(), UnitError> {
        for i in (0..self.units.len()).rev() {
            self.units[i].restart_at = None;
            let name = self.units[i].unit.name.clone();
            self.kill(&name, libc::SIGTERM);
            let t = Instant::now();
            while self.is_running(&name) {
                self.pump()?;
                self.units[i].restart_at = None;
                if t.elapsed() > STOP_TIMEOUT {
                    self.kill(&name, libc::SIGKILL);
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        Ok(())
    }

    /// The events of `unit`, by kind name, counted (for summaries).
    pub fn counts(&self, unit: &str) -> BTreeMap<&'static str, usize> {
        let mut m = BTreeMap::new();
        for e in self.events.iter().filter(|e| e.unit == unit) {
            let k = match e.kind {
                EventKind::Started(_) => "started",
                EventKind::Ready => "ready",
                EventKind::Watchdog => "watchdog",
                EventKind::Status(_) => "status",
                EventKind::WatchdogExpired => "watchdog-expired",
                EventKind::Exited { .. } => "exited",
                EventKind::Restarting => "restarting",
            };
            *m.entry(k).or_insert(0) += 1;
        }
        m
    }
}

impl Drop for UnitRunner {
    fn drop(&mut self) {
        for r in &mut self.units {
            if let Some(c) = r.child.as_mut() {
                let _ = c.kill();
                let _ = c.wait();
            }
            let _ = std::fs::remove_file(&r.socket_path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const UNIT: &str = "[Unit]\nDescription=x\n[Service]\nType=notify\nExecStart=/opt/p/bin/plant --config /etc/p/loop.toml\nUser=svc\nAmbientCapabilities=CAP_SYS_NICE CAP_IPC_LOCK\nCapabilityBoundingSet=CAP_SYS_NICE CAP_IPC_LOCK\nNoNewPrivileges=yes\nCPUAffinity=0 1\nCPUSchedulingPolicy=fifo\nCPUSchedulingPriority=80\nLimitRTPRIO=99\nLimitMEMLOCK=infinity\nWatchdogSec=5s\nRestart=on-failure\nRestartSec=1\nRestartPreventExitStatus=2 5\nProtectSystem=strict\n";

    #[test]
    fn a_unit_becomes_the_command_systemd_would_run() {
        let u = Unit::parse("p.service", UNIT).unwrap();
        assert!(u.notify);
        assert_eq!(u.watchdog, Some(Duration::from_secs(5)));
        assert_eq!(u.restart, Restart::OnFailure);
        assert_eq!(u.restart_prevent, vec![2, 5]);
        assert_eq!(u.not_emulated, vec!["ProtectSystem".to_string()]);
        let root = std::env::temp_dir().join(format!("unitrun-{}", std::process::id()));
        std::fs::create_dir_all(root.join("opt/p/bin")).unwrap();
        let (cmd, _) = u.command(&root);
        let argv: Vec<String> = std::iter::once(cmd.get_program())
            .chain(cmd.get_args())
            .map(|a| a.to_string_lossy().into_owned())
            .collect();
        let staged = root.join("opt/p/bin/plant").display().to_string();
        // What this machine lets the runner hand on (99 / unlimited with
        // CAP_SYS_RESOURCE, else the hard limits).
        let (rt, mem) = (
            feasible_limit("rtprio", "99").0,
            feasible_limit("memlock", "infinity").0,
        );
        assert_eq!(
            argv,
            [
                "prlimit",
                &format!("--rtprio={rt}:{rt}"),
                &format!("--memlock={mem}:{mem}"),
                "--",
                "taskset",
                "-c",
                "0,1",
                "chrt",
                "--fifo",
                "80",
                "setpriv",
                "--reuid=svc",
                "--regid=svc",
                "--init-groups",
                "--inh-caps=+sys_nice,+ipc_lock",
                "--ambient-caps=+sys_nice,+ipc_lock",
                "--bounding-set=-all,+sys_nice,+ipc_lock",
                "--no-new-privs",
                "--",
                &staged,
                "--config",
                "/etc/p/loop.toml",
            ]
        );
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn an_environment_file_overrides_environment_and_fills_exec_start() {
        let root = std::env::temp_dir().join(format!("unitrun-env-{}", std::process::id()));
        std::fs::create_dir_all(root.join("etc/default")).unwrap();
        let text = "[Service]\nEnvironment=CONFIG=/etc/p/loop.toml OTHER=1\n\
                    EnvironmentFile=-/etc/default/p\nEnvironmentFile=-/etc/default/none\n\
                    ExecStart=/bin/echo --config ${CONFIG} x${UNSET}y\n";
        let u = Unit::parse("p.service", text).unwrap();
        let argv = |u: &Unit| {
            let (cmd, notes) = u.command(&root);
            let args: Vec<String> = cmd
                .get_args()
                .map(|a| a.to_string_lossy().into_owned())
                .collect();
            (args, notes)
        };
        assert_eq!(argv(&u).0, ["--config", "/etc/p/loop.toml", "xy"]);
        std::fs::write(
            root.join("etc/default/p"),
            "# the host's side\nCONFIG=\"/etc/p/cross-host/plant-host.toml\"\n",
        )
        .unwrap();
        let (args, notes) = argv(&u);
        assert_eq!(
            args,
            ["--config", "/etc/p/cross-host/plant-host.toml", "xy"]
        );
        assert!(notes.is_empty(), "{notes:?}");
        // Without `-`, a missing file is said.
        let strict = Unit::parse(
            "p.service",
            &text.replace("-/etc/default/none", "/etc/default/none"),
        )
        .unwrap();
        assert!(argv(&strict)
            .1
            .iter()
            .any(|n| n.contains("/etc/default/none")));
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn bad_values_name_the_unit_key_and_rule() {
        let e = Unit::parse(
            "p.service",
            "[Service]\nExecStart=/bin/true\nRestart=sometimes\n",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("p.service") && e.contains("Restart=sometimes"),
            "{e}"
        );
        let e = Unit::parse("p.service", "[Service]\nType=notify\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("ExecStart"), "{e}");
    }
}

/// Arguments of `unit-run`.
#[derive(Debug, Clone, clap::Args)]
pub struct UnitsArgs {
    /// The root the units were installed under (install.sh's DESTDIR; `/`
    /// for a real install).
    #[arg(long, default_value = "/", value_name = "DIR")]
    pub root: PathBuf,
    /// Where the unit files are (default: <root>/usr/local/lib/systemd/system).
    #[arg(long, value_name = "DIR")]
    pub unit_dir: Option<PathBuf>,
    /// Where each unit's output goes (`<unit>.log`) and the notify sockets live.
    #[arg(long, default_value = "unit-journal", value_name = "DIR")]
    pub journal: PathBuf,
    /// Stop after this many seconds (0: at Ctrl-C or SIGTERM).
    #[arg(long, default_value_t = 0.0, value_name = "S")]
    pub duration: f64,
    /// The units, started in this order.
    #[arg(default_values_t = ["puma-ilc-plant.service".to_string(), "puma-ilc-controller.service".to_string()])]
    pub units: Vec<String>,
}

fn print_event(e: &Event) {
    let what = match &e.kind {
        EventKind::Started(pid) => format!("started (pid {pid})"),
        EventKind::Ready => "READY".into(),
        EventKind::Watchdog => return,
        EventKind::Status(s) => format!("status: {s}"),
        EventKind::WatchdogExpired => "WATCHDOG EXPIRED: killed with SIGABRT".into(),
        EventKind::Exited { code, signal } => match (code, signal) {
            (Some(c), _) => format!("exited with {c}"),
            (_, Some(s)) => format!("killed by signal {s}"),
            _ => "exited".into(),
        },
        EventKind::Restarting => "restarting (Restart=)".into(),
    };
    println!("{:>9.3} s  {:<30} {what}", e.at.as_secs_f64(), e.unit);
}

/// `unit-run`: starts the installed units as systemd would and prints
/// what they do until the duration passes or a stop signal arrives.
pub fn run(args: &UnitsArgs) -> anyhow::Result<u8> {
    loop_platform::signals::install_stop_handlers()?;
    let unit_dir = args
        .unit_dir
        .clone()
        .unwrap_or_else(|| args.root.join("usr/local/lib/systemd/system"));
    let names: Vec<&str> = args.units.iter().map(String::as_str).collect();
    let mut r = UnitRunner::new(&args.root, &unit_dir, &names, &args.journal)?;
    let started = Instant::now();
    let mut shown = 0;
    let mut show = |r: &UnitRunner| {
        r.events[shown..].iter().for_each(print_event);
        shown = r.events.len();
    };
    let result = r.start();
    for n in &r.notes {
        println!("note: {n}");
    }
    show(&r);
    result?;
    let done = |r: &UnitRunner| {
        loop_platform::signals::stop_requested()
            || (args.duration > 0.0 && started.elapsed().as_secs_f64() >= args.duration)
            || !names.iter().any(|u| {
                r.is_running(u)
                    || r.events
                        .iter()
                        .rev()
                        .find(|e| e.unit == *u)
                        .is_some_and(|e| e.kind == EventKind::Restarting)
            })
    };
    while !done(&r) {
        r.pump()?;
        show(&r);
        std::thread::sleep(Duration::from_millis(50));
    }
    r.stop()?;
    show(&r);
    for u in &names {
        println!("{u}: {:?}", r.counts(u));
    }
    Ok(0)
}
