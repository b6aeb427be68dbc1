//! The loop contract across the network (of the default robot's
//! [`common::JOINTS`] joints): the plant-side bridge answers it
//! on a queryable, the controller-side bridge compares it with its own
//! before it offers the loop's services to the controller.

/// The contract of `cfg` as text, one `key=value` per line.
pub fn encode(cfg: &common::Config) -> String {
    common::ipc::contract(cfg, common::JOINTS)
        .into_iter()
        .map(|(k, v)| format!("{k}={v}\n"))
        .collect()
}

/// Every difference between the plant side's contract text and `cfg`'s,
/// as `key: the plant's side has X, this side has Y`; empty when they agree.
pub fn differences(theirs: &str, cfg: &common::Config) -> Vec<String> {
    let lookup = |key: &str| {
        theirs
            .lines()
            .filter_map(|l| l.split_once('='))
            .find(|(k, _)| *k == key)
            .map(|(_, v)| v.to_string())
    };
    common::ipc::contract(cfg, common::JOINTS)
        .into_iter()
        .filter_map(|(k, mine)| match lookup(k) {
            Some(t) if t == mine => None,
            Some(t) => Some(format!(
                "{k}: the plant's side has {t}, this side has {mine}"
            )),
            None => Some(format!(
                "{k}: the plant's side does not say, this side has {mine}"
            )),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_contracts_agree_and_each_difference_is_named() {
        let a = common::Config::default();
        assert!(differences(&encode(&a), &a).is_empty());
        let b = common::Config::load(
            None,
            &[
                "task.trials=5".into(),
                "task.period-us=500".into(),
                "plant.deadline-us=500".into(),
            ],
        )
        .unwrap();
        let d = differences(&encode(&a), &b);
        assert_eq!(d.len(), 3, "period, ticks per trial, trials: {d:?}");
        assert!(d
            .iter()
            .any(|l| l == "trials: the plant's side has 40, this side has 5"));
        assert!(differences("", &a)[0].contains("does not say"));
    }
}

#[cfg(test)]
mod deployment_tests {
    use super::*;
    use std::path::Path;

    /// A deployment file, with its certificate paths pointed at a file that
    /// exists here (the real ones live on the hosts).
    fn load(name: &str) -> common::Config {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let any = root.join("Cargo.toml").display().to_string();
        let sets: Vec<String> = ["tls-ca", "tls-cert", "tls-key"]
            .iter()
            .map(|k| format!("bridge.{k}={any:?}"))
            .collect();
        let path = root.join("deploy/config/cross-host").join(name);
        common::Config::load(Some(&path), &sets).unwrap_or_else(|e| panic!("{name}: {e}"))
    }

    #[test]
    fn the_deployment_pair_agrees_and_its_endpoints_meet_over_tls() {
        let (p, c) = (load("plant-host.toml"), load("controller-host.toml"));
        assert!(
            differences(&encode(&p), &c).is_empty(),
            "same loop on both hosts"
        );
        assert_eq!(
            p.bridge.listen, c.bridge.connect,
            "the controller's host dials the plant's"
        );
        assert!(
            p.bridge.uses_tls() && c.bridge.uses_tls() && !p.bridge.insecure && !c.bridge.insecure
        );
        assert!(p.bridge.check_reachable().is_ok() && c.bridge.check_reachable().is_ok());
        assert_eq!(p.bridge.key_prefix, c.bridge.key_prefix);
        assert_eq!(p.services.prefix, c.services.prefix);
    }
}
