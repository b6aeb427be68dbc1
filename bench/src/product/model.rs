//! `bench model`: the dynamics of a URDF's serial chain at one state, for a
//! user checking a robot description (docs/model.md, "Any serial arm").

use anyhow::Context;
use arm::chain::{Chain, JointKind};
use arm::dynamics::Dynamics;
use bench_report::input::BadInput;
use std::path::PathBuf;

/// Arguments of `bench model`.
#[derive(Debug, Clone, clap::Args)]
pub struct ModelArgs {
    /// The robot description.
    #[arg(long, value_name = "FILE", required_unless_present = "robot")]
    pub urdf: Option<PathBuf>,
    /// A robot folder (as `bench run --robot`): its `robot.toml` gives the
    /// URDF, base, tip and armature.
    #[arg(long, value_name = "NAME", conflicts_with_all = ["urdf", "base", "tip", "armature"])]
    pub robot: Option<String>,
    /// The chain's base link (default: the URDF's root).
    #[arg(long, value_name = "LINK")]
    pub base: Option<String>,
    /// The chain's tip link (needed where the tree branches).
    #[arg(long, value_name = "LINK")]
    pub tip: Option<String>,
    /// Joint positions, base to tip (rad or m; a continuous joint's angle).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    pub q: Vec<f64>,
    /// Joint velocities (default: zero).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub qd: Vec<f64>,
    /// Joint torques or forces: adds `qdd`, the forward dynamics (no friction).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub tau: Vec<f64>,
    /// Armature per joint (kg m², added to M's diagonal; default: zero).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub armature: Vec<f64>,
    /// One JSON object on standard output instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// What `bench model --json` prints.
#[derive(Debug, serde::Serialize)]
pub struct ModelReport {
    /// The moving joints, base to tip.
    pub joints: Vec<String>,
    /// M(q), armature included, by rows.
    pub mass_matrix: Vec<Vec<f64>>,
    /// C(q, q̇)q̇ + G(q).
    pub bias: Vec<f64>,
    /// G(q).
    pub gravity: Vec<f64>,
    /// M⁻¹(τ − bias), when `--tau` is given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub qdd: Option<Vec<f64>>,
}

/// Runs `bench model`.
pub fn run(a: &ModelArgs) -> anyhow::Result<u8> {
    let a = &with_robot(a)?;
    let urdf = a.urdf.clone().unwrap_or_default();
    let text =
        std::fs::read_to_string(&urdf).with_context(|| format!("reading {}", urdf.display()))?;
    let chain = Chain::from_urdf(&text, a.base.as_deref(), a.tip.as_deref())
        .map_err(|e| BadInput::new(&urdf, e.to_string()))?;
    let n = chain.len();
    let names: Vec<String> = chain.joints.iter().map(|j| j.name.clone()).collect();
    // A wrong vector is a usage error (exit 2), naming the flag and the joints.
    let vector =
        |flag: &str, v: &[f64], default: bool| -> Result<Vec<f64>, loop_core::ConfigError> {
            let bad = |rule: String| loop_core::ConfigError::Override {
                arg: format!(
                    "--{flag} {}",
                    v.iter().map(f64::to_string).collect::<Vec<_>>().join(",")
                ),
                rule,
            };
            match v.len() {
                0 if default => Ok(vec![0.0; n]),
                k if k == n && v.iter().all(|x| x.is_finite()) => Ok(v.to_vec()),
                k if k == n => Err(bad("every value must be a finite number".into())),
                k => Err(bad(format!(
                    "{k} values for {n} joints ({})",
                    names.join(", ")
                ))),
            }
        };
    let (q, qd) = (vector("q", &a.q, false)?, vector("qd", &a.qd, true)?);
    let armature = vector("armature", &a.armature, true)?;
    let tau = if a.tau.is_empty() {
        None
    } else {
        Some(vector("tau", &a.tau, false)?)
    };
    let report = evaluate(chain.clone(), &armature, &q, &qd, tau.as_deref());
    if a.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", table(&chain, &report));
    }
    Ok(0)
}

/// The arguments with `--robot` replaced by its URDF, base, tip and armature.
fn with_robot(a: &ModelArgs) -> anyhow::Result<ModelArgs> {
    let mut out = a.clone();
    let Some(name) = &a.robot else {
        return Ok(out);
    };
    let file = loop_platform::cli::robot_config(name)?;
    let cfg = loop_core::Config::load(Some(&file), &[])?;
    let r = &cfg.robot;
    if r.urdf.is_empty() {
        anyhow::bail!(
            "--robot {name}: {} names the closed-form PUMA-3, which has no URDF; give --urdf robots/puma560-3/puma560-3.urdf for its chain",
            file.display()
        );
    }
    let some = |s: &str| (!s.is_empty()).then(|| s.to_string());
    out.urdf = Some(PathBuf::from(&r.urdf));
    (out.base, out.tip) = (some(&r.base), some(&r.tip));
    out.armature = r.armature.to_vec();
    Ok(out)
}

/// The dynamics of `chain` at one state.
pub fn evaluate(
    chain: Chain,
    armature: &[f64],
    q: &[f64],
    qd: &[f64],
    tau: Option<&[f64]>,
) -> ModelReport {
    let n = chain.len();
    let joints = chain.joints.iter().map(|j| j.name.clone()).collect();
    let mut d = Dynamics::new(chain, armature);
    let m = d.mass_matrix(q);
    let mass_matrix = (0..n)
        .map(|r| (0..n).map(|c| m[(r, c)]).collect())
        .collect();
    let (mut bias, mut gravity) = (vec![0.0; n], vec![0.0; n]);
    d.bias(q, qd, &mut bias);
    d.gravity(q, &mut gravity);
    let qdd = tau.map(|t| {
        let mut out = vec![0.0; n];
        d.forward(q, qd, t, &mut out);
        out
    });
    ModelReport {
        joints,
        mass_matrix,
        bias,
        gravity,
        qdd,
    }
}

/// The readable form: one row per joint with its limits, then M.
fn table(chain: &Chain, r: &ModelReport) -> String {
    let mut s = format!(
        "chain from `{}` to `{}`: {} moving joints\n\n",
        chain.base,
        chain.tip,
        chain.len()
    );
    s += &format!(
        "{:<24} {:>9} {:>21} {:>9} {:>9} {:>12} {:>12} {:>12}\n",
        "joint", "kind", "limits", "velocity", "effort", "bias", "gravity", "qdd"
    );
    for (i, j) in chain.joints.iter().enumerate() {
        let kind = match j.kind {
            JointKind::Revolute if j.lower.is_infinite() => "continuous",
            JointKind::Revolute => "revolute",
            JointKind::Prismatic => "prismatic",
        };
        let qdd = r
            .qdd
            .as_ref()
            .map_or("-".to_string(), |v| format!("{:.6}", v[i]));
        s += &format!(
            "{:<24} {:>9} {:>21} {:>9.3} {:>9.1} {:>12.6} {:>12.6} {:>12}\n",
            j.name,
            kind,
            format!("[{:.3}, {:.3}]", j.lower, j.upper),
            j.velocity,
            j.effort,
            r.bias[i],
            r.gravity[i],
            qdd
        );
    }
    s += "\nmass matrix M(q):\n";
    for row in &r.mass_matrix {
        let cells: Vec<String> = row.iter().map(|v| format!("{v:>12.6}")).collect();
        s += &format!("{}\n", cells.join(" "));
    }
    s
}
