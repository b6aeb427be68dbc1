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
    zenoh_config_as(b, b.mode.name(), connect_timeout)
}

/// [`zenoh_config`] in the zenoh mode `mode` (`peer`, `client`, `router`).
fn zenoh_config_as(
    b: &BridgeConfig,
    mode: &str,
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
    set("mode", json_str(mode))?;
    set("listen/endpoints", list(&b.listen))?;
    set("connect/endpoints", list(&b.connect))?;
    set("scouting/multicast/enabled", b.scouting.to_string())?;
    set("scouting/gossip/enabled", b.scouting.to_string())?;
    // A link silent for a lease is closed (4 keep-alives per lease keep an
    // idle one open); a closed connect endpoint is dialled again from a
    // fifth of a lease on, so a peer that died and came back is found
    // within about a lease and a half.
    set("transport/link/tx/lease", b.lease_ms.to_string())?;
    set("transport/link/tx/keep_alive", "4".into())?;
    if !b.connect.is_empty() {
        set(
            "connect/timeout_ms",
            connect_timeout.as_millis().to_string(),
        )?;
        set("connect/exit_on_failure", "true".into())?;
        let period = (b.lease_ms / 5).max(20);
        set(
            "connect/retry",
            format!(
                "{{period_init_ms: {period}, period_max_ms: {}, period_increase_factor: 2}}",
                b.lease_ms
            ),
        )?;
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

/// Opens a zenoh router on the endpoints of `b` (`loop-bridge router`):
/// zenoh's own routing between the clients that connect to it, with the
/// same TLS, lease and scouting as a bridge's session.
pub fn open_router(b: &BridgeConfig) -> Result<zenoh::Session, SessionError> {
    use zenoh::Wait;
    let config = zenoh_config_as(b, "router", Duration::ZERO)?;
    zenoh::open(config).wait().map_err(|e| SessionError::Open {
        listen: b.listen.clone(),
        connect: b.connect.clone(),
        detail: e.to_string(),
    })
}

/// What a credential file or its folder may be: who owns it and who else
/// may touch it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileAccess {
    /// Permission bits (`st_mode & 0o7777`).
    pub mode: u32,
    /// Owner's uid.
    pub uid: u32,
    /// A folder (else a regular file).
    pub dir: bool,
}

/// The rule `a` breaks, for a file of kind `private` (the key) or not,
/// read by a process of uid `euid`; None when it keeps them all. Owned by
/// this user or root; never writable by group or others (whoever could
/// write the authority or a certificate could let a stranger in); a
/// private key readable by its owner and group only.
pub fn credential_rule(a: FileAccess, private: bool, euid: u32) -> Option<&'static str> {
    if a.uid != euid && a.uid != 0 {
        return Some("must be owned by root or by the bridge's own user (chown root:puma-ilc)");
    }
    if a.mode & 0o022 != 0 {
        return Some(if a.dir {
            "the certificates' folder must not be writable by group or others (chmod 0750)"
        } else {
            "must not be writable by group or others (chmod 0640)"
        });
    }
    if private && !a.dir && a.mode & 0o007 != 0 {
        return Some("a private key must not be readable by others (chmod 0640, group puma-ilc)");
    }
    None
}

/// Checks the mode and owner of the TLS files of `b`, and of the folders
/// that hold them, before the bridge reads them: a config error names the
/// key, the path with its mode and owner, and the rule.
pub fn check_credentials(b: &BridgeConfig) -> Result<(), loop_core::ConfigError> {
    use std::os::unix::fs::MetadataExt;
    if !b.uses_tls() {
        return Ok(());
    }
    let euid = loop_platform::sys::effective_uid();
    for (key, file, private) in [
        ("bridge.tls-ca", &b.tls_ca, false),
        ("bridge.tls-cert", &b.tls_cert, false),
        ("bridge.tls-key", &b.tls_key, true),
    ] {
        let path = std::path::Path::new(file.as_str());
        let folder = path.parent().filter(|p| !p.as_os_str().is_empty());
        for (p, private) in std::iter::once((path, private)).chain(folder.map(|d| (d, false))) {
            let invalid = |value: String, rule: &str| loop_core::ConfigError::Invalid {
                key: key.into(),
                value,
                rule: rule.into(),
            };
            let m = std::fs::metadata(p)
                .map_err(|e| invalid(format!("{p:?}"), &format!("cannot be read: {e}")))?;
            let access = FileAccess {
                mode: m.mode() & 0o7777,
                uid: m.uid(),
                dir: m.is_dir(),
            };
            if let Some(rule) = credential_rule(access, private, euid) {
                let value = format!("{p:?} (mode {:04o}, owner uid {})", access.mode, access.uid);
                return Err(invalid(value, rule));
            }
        }
    }
    Ok(())
}

/// How long a stopping bridge waits for zenoh to close its session.
pub const CLOSE_LIMIT: Duration = Duration::from_secs(1);

/// Closes `session`, waiting at most `limit`; false when it took longer.
/// zenoh's close waits up to 10 s for a link whose peer is gone or going
/// (both hosts stopping at once), longer than a unit's stop should take;
/// a link left open is closed by the peer's lease.
pub fn close_within(session: zenoh::Session, limit: Duration) -> bool {
    use zenoh::Wait;
    let (done, closed) = std::sync::mpsc::channel();
    let spawned = std::thread::Builder::new()
        .name("zenoh-close".into())
        .spawn(move || {
            let _ = session.close().wait();
            let _ = done.send(());
        });
    spawned.is_ok() && closed.recv_timeout(limit).is_ok()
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
    use super::{credential_rule, FileAccess};

    #[test]
    fn credentials_are_refused_for_a_stranger_owner_a_writable_file_or_a_readable_key() {
        let f = |mode, uid| FileAccess {
            mode,
            uid,
            dir: false,
        };
        let d = |mode, uid| FileAccess {
            mode,
            uid,
            dir: true,
        };
        // As deploy/cross-host/make-certs.sh --install leaves them.
        assert_eq!(credential_rule(f(0o640, 0), true, 998), None);
        assert_eq!(credential_rule(f(0o644, 0), false, 998), None);
        assert_eq!(credential_rule(d(0o750, 0), false, 998), None);
        assert_eq!(credential_rule(f(0o600, 998), true, 998), None);
        let refused = [
            (f(0o644, 0), true, "private key"),
            (f(0o604, 0), true, "private key"),
            (f(0o660, 0), true, "writable"),
            (f(0o646, 0), false, "writable"),
            (d(0o770, 0), false, "folder"),
            (d(0o757, 0), false, "folder"),
            (f(0o640, 1000), true, "owned"),
            (d(0o750, 1000), false, "owned"),
        ];
        for (a, private, says) in refused {
            let rule = credential_rule(a, private, 998);
            assert!(rule.is_some_and(|r| r.contains(says)), "{a:?}: {rule:?}");
        }
    }

    #[test]
    fn a_key_readable_by_others_is_a_config_error_naming_key_path_mode_and_rule() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("bridge-creds-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o750)).unwrap();
        let (ca, cert, key) = (dir.join("ca.pem"), dir.join("c.pem"), dir.join("k.pem"));
        for (p, mode) in [(&ca, 0o644), (&cert, 0o644), (&key, 0o644)] {
            std::fs::write(p, "x").unwrap();
            std::fs::set_permissions(p, std::fs::Permissions::from_mode(mode)).unwrap();
        }
        let mut b = loop_core::Config::load(None, &[]).unwrap().bridge;
        b.listen = vec!["quic/127.0.0.1:7447".into()];
        b.tls_ca = ca.display().to_string();
        b.tls_cert = cert.display().to_string();
        b.tls_key = key.display().to_string();
        let e = super::check_credentials(&b).unwrap_err().to_string();
        for part in ["bridge.tls-key", "k.pem", "mode 0644", "readable by others"] {
            assert!(e.contains(part), "{part:?} missing from: {e}");
        }
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o640)).unwrap();
        super::check_credentials(&b).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = super::check_credentials(&b).unwrap_err().to_string();
        assert!(e.contains("bridge.tls-ca") && e.contains("folder"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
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
