//! `[bridge]`: how a cross-host bridge reaches its peer over zenoh
//! (docs/cross-host.md). Plant and controller never read it; only the
//! bridge does, and it refuses to start on a section that cannot work.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// The zenoh session mode of a bridge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BridgeMode {
    /// A peer: it listens, connects, or both.
    Peer,
    /// A client: it only connects (to a peer bridge or a zenoh router).
    Client,
}

impl BridgeMode {
    /// The name zenoh's configuration uses.
    pub fn name(self) -> &'static str {
        match self {
            BridgeMode::Peer => "peer",
            BridgeMode::Client => "client",
        }
    }
}

/// `[bridge]`: mode, endpoints, key prefix, scouting and TLS.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct BridgeConfig {
    /// Zenoh session mode.
    pub mode: BridgeMode,
    /// Endpoints this bridge listens on (`quic/HOST:PORT`, `tcp/HOST:PORT`).
    pub listen: Vec<String>,
    /// Endpoints this bridge connects to.
    pub connect: Vec<String>,
    /// First part of every key expression of the loop.
    pub key_prefix: String,
    /// Multicast and gossip scouting (discovery of peers on the network).
    pub scouting: bool,
    /// Allows plain `tcp/` endpoints: no authentication, no encryption.
    pub insecure: bool,
    /// PEM file of the certificate authority both bridges trust.
    pub tls_ca: String,
    /// PEM file of this bridge's certificate (signed by `tls-ca`).
    pub tls_cert: String,
    /// PEM file of this bridge's private key.
    pub tls_key: String,
    /// Lease of a zenoh link (ms): a silent link is closed, and its
    /// endpoint dialled again, after this.
    pub lease_ms: u32,
    /// Core of the bridge's forwarding threads (-1 = do not pin).
    pub cpu: i32,
    /// SCHED_FIFO priority of the forwarding threads (0 = default policy).
    pub priority: i32,
}

/// The scheme of an endpoint, whether or not this bridge speaks it.
fn scheme(endpoint: &str) -> Option<&str> {
    let (scheme, addr) = endpoint.split_once('/')?;
    let (host, port) = addr.rsplit_once(':')?;
    let port_ok = port
        .split('#')
        .next()
        .is_some_and(|p| p.parse::<u16>().is_ok());
    (!host.is_empty() && port_ok).then_some(scheme)
}

impl BridgeConfig {
    /// Every endpoint, listen first.
    pub fn endpoints(&self) -> impl Iterator<Item = (&'static str, &String)> {
        let l = self.listen.iter().map(|e| ("bridge.listen", e));
        l.chain(self.connect.iter().map(|e| ("bridge.connect", e)))
    }

    /// True when any endpoint is `quic/` (QUIC carries TLS 1.3).
    pub fn uses_tls(&self) -> bool {
        self.endpoints().any(|(_, e)| scheme(e) == Some("quic"))
    }

    /// Makes the TLS paths absolute, beside the configuration file `dir`.
    pub fn resolve_paths(&mut self, dir: &Path) {
        for p in [&mut self.tls_ca, &mut self.tls_cert, &mut self.tls_key] {
            if !p.is_empty() && Path::new(p.as_str()).is_relative() {
                *p = dir.join(p.as_str()).display().to_string();
            }
        }
    }

    /// The rules every `[bridge]` section keeps (plant and controller
    /// included: a file with a broken bridge section is a broken file).
    pub(crate) fn validate(&self, bad: &mut impl FnMut(&str, String, &str)) {
        let b = self;
        let prefix_ok = !b.key_prefix.is_empty()
            && b.key_prefix.len() <= 64
            && b.key_prefix.split('/').all(|part| {
                !part.is_empty()
                    && part
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
            });
        if !prefix_ok {
            bad(
                "bridge.key-prefix",
                format!("{:?}", b.key_prefix),
                "must be 1..64 characters of [A-Za-z0-9_-] in /-separated parts (no wildcards)",
            );
        }
        for (key, e) in b.endpoints() {
            let rule = match scheme(e) {
                Some("quic") => continue,
                Some("tcp") if b.insecure => continue,
                Some("tcp") => "plain tcp/ has no authentication and no encryption: use quic/ with bridge.tls-ca, tls-cert and tls-key, or say bridge.insecure = true",
                // zenoh 1.10's TLS link reads and writes one rustls stream
                // from two tasks at once; a bridge here crashed on it after a
                // link outage (docs/cross-host.md, "Why QUIC").
                Some("tls") => "zenoh's tls/ link is unsound under concurrent reads and writes (eclipse-zenoh/zenoh#2557): use quic/, which carries the same mutual TLS",
                _ => "must be quic/HOST:PORT or tcp/HOST:PORT",
            };
            bad(key, format!("{e:?}"), rule);
        }
        if b.uses_tls() {
            for (key, path) in [
                ("bridge.tls-ca", &b.tls_ca),
                ("bridge.tls-cert", &b.tls_cert),
                ("bridge.tls-key", &b.tls_key),
            ] {
                if !Path::new(path).is_file() {
                    bad(
                        key,
                        format!("{path:?}"),
                        "a quic/ endpoint needs this PEM file (its TLS; a relative path is read beside the configuration file)",
                    );
                }
            }
        }
        if !(100..=60_000).contains(&b.lease_ms) {
            bad(
                "bridge.lease-ms",
                b.lease_ms.to_string(),
                "must be 100..60000: shorter than 100 ms a stall of the machine closes a live link; longer than a minute a dead peer holds the loop",
            );
        }
        if !(-1..=1023).contains(&b.cpu) {
            bad(
                "bridge.cpu",
                b.cpu.to_string(),
                "must be -1 (do not pin) or a core number",
            );
        }
        if !(0..=99).contains(&b.priority) {
            bad(
                "bridge.priority",
                b.priority.to_string(),
                "must be 0 (default policy) or a SCHED_FIFO priority 1..99",
            );
        }
    }

    /// The rule of a bridge that is about to start: it must have a way to
    /// reach its peer.
    pub fn check_reachable(&self) -> Result<(), crate::ConfigError> {
        let rule = match self.mode {
            BridgeMode::Client if self.connect.is_empty() => {
                "a client bridge needs at least one bridge.connect endpoint"
            }
            BridgeMode::Peer if self.connect.is_empty() && self.listen.is_empty() => {
                "a bridge needs at least one endpoint in bridge.listen or bridge.connect (scouting alone is not used for the loop)"
            }
            _ => return Ok(()),
        };
        Err(crate::ConfigError::Invalid {
            key: "bridge.connect".into(),
            value: format!("{:?}", self.connect),
            rule: rule.into(),
        })
    }
}
