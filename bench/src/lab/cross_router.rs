//! The router of `bench cross-host --router`: a third namespace host on a
//! link of its own to each of the other two (10.77.1.0/24 to the plant's,
//! 10.77.2.0/24 to the controller's, no forwarding between them), running
//! `loop-bridge router`, zenoh's router, with mutual TLS on both legs. The
//! bridges connect to it in client mode; killed and started again, it is
//! a link outage to both.

use crate::lab::netns::{self, Host};
use anyhow::Context;
use bench_report::cross_host::RouterReport;
use loop_core::Config;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

/// The router's host, its configuration and its process.
pub struct Router {
    /// The third host.
    pub host: Host,
    /// Its address on the plant's link, then on the controller's.
    pub addresses: [String; 2],
    endpoints: Vec<String>,
    config: PathBuf,
    bridge: PathBuf,
    log: PathBuf,
    child: Option<Child>,
    starts: u32,
    exits: Vec<Option<i32>>,
}

impl Router {
    /// Makes the router's host and joins it to both others.
    pub fn join(plant: &mut Host, ctrl: &mut Host) -> anyhow::Result<(Host, [String; 2])> {
        let mut host = Host::start("router")?;
        netns::join_on(plant, &mut host, 1)?;
        let on_plant = host.address.clone();
        netns::join_on(ctrl, &mut host, 2)?;
        let on_ctrl = host.address.clone();
        Ok((host, [on_plant, on_ctrl]))
    }

    /// The router of `host`, its configuration written beside the hosts':
    /// the loop's, listening on both addresses with the router's certificate.
    pub fn new(
        (host, addresses): (Host, [String; 2]),
        cfg: &Config,
        dir: &Path,
        endpoint: impl Fn(&str) -> String,
        certs: Option<&Path>,
        bridge: &Path,
    ) -> anyhow::Result<Router> {
        let mut c = cfg.clone();
        c.bridge.listen = addresses.iter().map(|a| endpoint(a)).collect();
        c.bridge.connect = Vec::new();
        if let Some(d) = certs {
            c.bridge.tls_ca = d.join("ca.pem").display().to_string();
            c.bridge.tls_cert = d.join("router.pem").display().to_string();
            c.bridge.tls_key = d.join("router-key.pem").display().to_string();
        }
        c.validate()?;
        let config = dir.join("router.toml");
        std::fs::write(&config, c.to_toml_string())?;
        Ok(Router {
            host,
            addresses,
            endpoints: c.bridge.listen.clone(),
            config,
            bridge: bridge.to_path_buf(),
            log: dir.join("router.log"),
            child: None,
            starts: 0,
            exits: Vec::new(),
        })
    }

    /// Starts `loop-bridge router` on its host, its standard error
    /// appended to `router.log`, and waits until it listens.
    pub fn start(&mut self) -> anyhow::Result<()> {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.log)?;
        let before = std::fs::read_to_string(&self.log).unwrap_or_default().len();
        let mut cmd = self.host.command(&self.bridge);
        let child = crate::child::tie_to_this_process(&mut cmd)
            .arg("router")
            .arg("--config")
            .arg(&self.config)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::from(log))
            .spawn()
            .context("starting loop-bridge router on the router's host")?;
        self.child = Some(child);
        self.starts += 1;
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(20) {
            let text = std::fs::read_to_string(&self.log).unwrap_or_default();
            if text[before.min(text.len())..].contains("router up on") {
                return Ok(());
            }
            if let Some(Some(s)) = self.child.as_mut().map(|c| c.try_wait().ok().flatten()) {
                anyhow::bail!("loop-bridge router exited with {s}: {}", text.trim());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        anyhow::bail!("loop-bridge router did not come up in 20 s (router.log)")
    }

    /// Kills the router with SIGKILL (a crash: no link is closed).
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            self.exits.push(c.wait().ok().and_then(|s| s.code()));
        }
    }

    /// Stops the router with SIGTERM and says what it did.
    pub fn finish(mut self) -> RouterReport {
        if let Some(c) = self.child.take() {
            self.exits.push(super::cross_host::stop(c));
        }
        RouterReport {
            endpoints: self.endpoints,
            starts: self.starts,
            exits: self.exits,
        }
    }
}
