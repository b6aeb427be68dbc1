//! Two "hosts" on one machine: each a network and mount namespace
//! (`unshare --net --mount`) with a private tmpfs on /dev/shm and on
//! iceoryx2's root, so shared memory cannot leak between them, joined by a
//! veth pair with addresses on that private link only. No init system runs
//! in them; a `sleep` holds each namespace open, and processes enter it
//! with `nsenter`.

use anyhow::{bail, Context};
use std::io::BufRead;
use std::process::{Child, Command, Stdio};

/// The mounts and the loopback of a fresh host, then a line on stdout.
const SETUP: &str = "set -e
mount -t tmpfs -o size=512m,mode=1777 puma-host-shm /dev/shm
mkdir -p /tmp/iceoryx2
mount -t tmpfs -o mode=1777 puma-host-iceoryx2 /tmp/iceoryx2
ip link set lo up
echo up
exec sleep 86400";

/// One namespace host.
pub struct Host {
    /// Its name (`plant`, `controller`).
    pub name: String,
    holder: Child,
    /// The holder's pid: the namespaces' handle for `nsenter` and `ip`.
    pub pid: u32,
    /// Its address on the link.
    pub address: String,
    /// Its end of the veth pair.
    pub device: String,
}

impl Host {
    /// Starts a host; needs root (CAP_SYS_ADMIN and CAP_NET_ADMIN).
    pub fn start(name: &str) -> anyhow::Result<Host> {
        let mut holder = crate::child::tie_to_this_process(&mut Command::new("unshare"))
            .args([
                "--net",
                "--mount",
                "--propagation",
                "private",
                "--",
                "sh",
                "-c",
                SETUP,
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .context("starting `unshare --net --mount` (util-linux)")?;
        let mut line = String::new();
        let out = holder.stdout.take().expect("piped");
        std::io::BufReader::new(out).read_line(&mut line)?;
        if line.trim() != "up" {
            let _ = holder.kill();
            let err = holder
                .wait_with_output()
                .map(|o| String::from_utf8_lossy(&o.stderr).into_owned())
                .unwrap_or_default();
            bail!(
                "cannot make the {name} host (network and mount namespaces need root): {}",
                err.trim()
            );
        }
        let pid = holder.id();
        Ok(Host {
            name: name.into(),
            holder,
            pid,
            address: String::new(),
            device: String::new(),
        })
    }

    /// A command that runs `program` inside this host.
    pub fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new("nsenter");
        c.args(&self.enter()[1..]).arg(program);
        c
    }

    /// The command prefix that enters this host (`nsenter -t PID -n -m --`).
    pub fn enter(&self) -> Vec<String> {
        ["nsenter", "-t", &self.pid.to_string(), "-n", "-m", "--"]
            .map(str::to_string)
            .to_vec()
    }

    /// Runs `ip ARGS` inside this host.
    pub fn ip(&self, args: &[&str]) -> anyhow::Result<()> {
        run(
            self.command("ip").args(args),
            &format!("ip {} on {}", args.join(" "), self.name),
        )
    }

    /// Takes this host's end of the link down or up.
    pub fn link(&self, up: bool) -> anyhow::Result<()> {
        self.ip(&["link", "set", &self.device, if up { "up" } else { "down" }])
    }
}

impl Drop for Host {
    fn drop(&mut self) {
        let _ = self.holder.kill();
        let _ = self.holder.wait();
    }
}

fn run(cmd: &mut Command, what: &str) -> anyhow::Result<()> {
    let out = cmd.output().with_context(|| format!("running {what}"))?;
    if !out.status.success() {
        bail!("{what}: {}", String::from_utf8_lossy(&out.stderr).trim());
    }
    Ok(())
}

/// Joins two hosts with a veth pair, `a` at 10.77.0.1 and `b` at 10.77.0.2
/// (the link is theirs alone, so every pair may use the same addresses).
pub fn join(a: &mut Host, b: &mut Host) -> anyhow::Result<()> {
    join_on(a, b, 0)
}

/// Joins two hosts with a veth pair on 10.77.`net`.0/24, `a` at .1 and `b`
/// at .2; each host's `address` and `device` become this link's. A host
/// on two links (a router) routes nothing between them: IP forwarding is
/// off in a new namespace.
pub fn join_on(a: &mut Host, b: &mut Host, net: u8) -> anyhow::Result<()> {
    let tag = std::process::id() % 1_000_000;
    let (da, db) = (format!("xh{tag}n{net}a"), format!("xh{tag}n{net}b"));
    run(
        Command::new("ip").args(["link", "add", &da, "type", "veth", "peer", "name", &db]),
        "ip link add (veth)",
    )?;
    let (aa, ab) = (format!("10.77.{net}.1"), format!("10.77.{net}.2"));
    for (h, dev, addr) in [(&mut *a, &da, &aa), (&mut *b, &db, &ab)] {
        let pid = h.pid.to_string();
        run(
            Command::new("ip").args(["link", "set", dev, "netns", &pid]),
            "ip link set netns",
        )?;
        h.ip(&["addr", "add", &format!("{addr}/24"), "dev", dev])?;
        h.ip(&["link", "set", dev, "up"])?;
        (h.device, h.address) = (dev.clone(), addr.to_string());
    }
    Ok(())
}
