//! A zenoh session from the `[bridge]` section: mode, endpoints, scouting
//! and mutual TLS, and nothing else of zenoh's defaults that could make a
//! bridge talk to a stranger.

use loop_core::config::BridgeConfig;
use std::time::Duration;

/// A session that could not be set up or opened, with what to check.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// zenoh refused a configuration value.
    #[error("zenoh configuration {key} = {value}: {detail}")]
    Config {
        /// zenoh's key.
        key: String,
        /// The value.
        value: String,
        /// zenoh's message.
        detail: String,
    },
    /// zenoh could not open the session (a listen address in use, a peer
    /// not reachable or refusing this bridge's certificate in time).
    #[error("cannot open the zenoh session (listen {listen:?}, connect {connect:?}): {detail}. Check that the peer bridge runs, that the endpoints match, and that both certificates are signed by bridge.tls-ca")]
    Open {
        /// The listen endpoints.
        listen: Vec<String>,
        /// The connect endpoints.
        connect: Vec<String>,
        /// zenoh's message.
        detail: String,
    },
}

fn json_str(s: &str) -> String {
    serde_json::to_string(s).expect("a string serializes")
}

/// The zenoh configuration of a bridge. `connect_timeout`: how long the
/// bridge tries its connect endpoints before it gives up (a peer that
/// refuses its certificate never accepts it).
pub fn zenoh_config(
    b: &BridgeConfig,
    connect_timeout: Duration,
) -> Result<zenoh::Config, SessionError> {
    let mut c = zenoh::Config::default();
    let mut set = |key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| SessionError::Config {
                key: key.into(),
                value,
                detail: e.to_string(),
            })
    };
    let list = |v: &[String]| serde_json::to_string(v).expect("strings serialize");
    set("mode", json_str(b.mode.name()))?;
    set("listen/endpoints", list(&b.listen))?;
    set("connect/endpoints", list(&b.connect))?;
    set("scouting/multicast/enabled", b.scouting.to_string())?;
    set("scouting/gossip/enabled", b.scouting.to_string())?;
    if !b.connect.is_empty() {
        set(
            "connect/timeout_ms",
            connect_timeout.as_millis().to_string(),
        )?;
        set("connect/exit_on_failure", "true".into())?;
    }
    if b.uses_tls() {
        let tls = "transport/link/tls";
        set(&format!("{tls}/root_ca_certificate"), json_str(&b.tls_ca))?;
        set(&format!("{tls}/listen_certificate"), json_str(&b.tls_cert))?;
        set(&format!("{tls}/listen_private_key"), json_str(&b.tls_key))?;
        set(&format!("{tls}/connect_certificate"), json_str(&b.tls_cert))?;
        set(&format!("{tls}/connect_private_key"), json_str(&b.tls_key))?;
        set(&format!("{tls}/enable_mtls"), "true".into())?;
        set(&format!("{tls}/verify_name_on_connect"), "true".into())?;
    }
    Ok(c)
}

/// Opens the session of `b` (the warning of an insecure bridge is printed
/// by the caller, which knows its name).
pub fn open(b: &BridgeConfig, connect_timeout: Duration) -> Result<zenoh::Session, SessionError> {
    use zenoh::Wait;
    let config = zenoh_config(b, connect_timeout)?;
    zenoh::open(config).wait().map_err(|e| SessionError::Open {
        listen: b.listen.clone(),
        connect: b.connect.clone(),
        detail: e.to_string(),
    })
}

/// The start-up warning of a bridge with `insecure = true` and a plain
/// endpoint, or None.
pub fn insecure_warning(b: &BridgeConfig) -> Option<String> {
    let plain: Vec<&String> = b
        .endpoints()
        .filter(|(_, e)| e.starts_with("tcp/"))
        .map(|(_, e)| e)
        .collect();
    (b.insecure && !plain.is_empty()).then(|| {
        format!(
            "bridge.insecure = true: {plain:?} carry the loop in plain TCP, with no authentication and no encryption; anyone on the network can read the states and send torques. Use quic/ endpoints outside a closed test network"
        )
    })
}

#[cfg(test)]
mod tests {
    /// The zenoh version whose `tls/` link was read and found unsound
    /// (zenoh-link-tls's `LinkUnicastTls` hands one rustls stream to a
    /// reader and a writer task through an `UnsafeCell`), and the newest
    /// one published on 2026-12-25.
    const CHECKED_ZENOH: &str = "1.10.2";

    #[test]
    fn tls_links_stay_refused_while_zenoh_is_the_version_checked_for_2557() {
        let lock = include_str!("../../Cargo.lock");
        let zenoh = lock
            .split("[[package]]")
            .find(|p| p.contains("\nname = \"zenoh\"\n"))
            .and_then(|p| p.lines().find_map(|l| l.strip_prefix("version = ")))
            .map(|v| v.trim_matches('"'))
            .expect("zenoh in Cargo.lock");
        assert_eq!(
            zenoh, CHECKED_ZENOH,
            "zenoh moved from {CHECKED_ZENOH}: read the new zenoh-link-tls's src/unicast.rs \
             (eclipse-zenoh/zenoh#2557). If its stream is no longer shared by reader and writer \
             through an UnsafeCell, let loop_core's bridge validation accept tls/ and say so in \
             docs/cross-host.md; then set CHECKED_ZENOH to the new version"
        );
        let tls = ["bridge.listen=[\"tls/0.0.0.0:7447\"]".to_string()];
        let refused = loop_core::Config::load(None, &tls).unwrap_err().to_string();
        assert!(refused.contains("eclipse-zenoh/zenoh#2557"), "{refused}");
    }
}
