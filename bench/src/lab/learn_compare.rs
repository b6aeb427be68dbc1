//! `bench learn-compare`: several learning laws on one robot, offline and
//! side by side: each law's max|e| and RMS e per trial and joint, and what
//! its between-trials step took, in `compare.json`, a log-scale plot and a
//! Markdown table of the trials each law needs to reach two targets.

use crate::cli::TrialsArgs;
use anyhow::{bail, Context};
use arm::any_arm::LawModel;
use arm::SimulatedArm;
use bench_report::plots::{draw_grid, Panel, Series, PALETTE};
use ilc::metrics::TrialMetrics;
use ilc::{run_lockstep_of, FaultPattern, Resume};
use loop_core::config::LearningMode;
use loop_core::robot::{on_arm, OnArm};
use loop_core::Config;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Arguments of `bench learn-compare`.
#[derive(Debug, Clone, clap::Args)]
pub struct LearnCompareArgs {
    #[command(flatten)]
    /// The configuration, the trial shape, the output folder.
    pub trials: TrialsArgs,
    /// The laws, comma-separated: `paper` and `robust` are DO-ILC with that
    /// learning mode; any other name is a `controller.law`.
    #[arg(long, value_delimiter = ',', default_value = "paper,robust,noilc")]
    pub laws: Vec<String>,
    /// The controller's model against the plant: `inertia=1.2` makes its
    /// inertia 1.2 times the plant's (the plant's bodies at 1/1.2),
    /// `friction=0.5` the friction its model assumes half the plant's (the
    /// laws that model friction: noilc).
    #[arg(long, value_name = "inertia=X,friction=Y")]
    pub model_error: Option<String>,
    /// Skip the plot.
    #[arg(long)]
    pub no_plots: bool,
}

/// The controller's model error, as multiples of the plant's values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelError {
    /// The controller's inertia over the plant's.
    pub inertia: f64,
    /// The controller's friction over the plant's.
    pub friction: f64,
}

impl ModelError {
    /// Parses `inertia=X,friction=Y` (either may be left out: 1).
    pub fn parse(text: &str) -> anyhow::Result<ModelError> {
        let mut m = ModelError {
            inertia: 1.0,
            friction: 1.0,
        };
        for part in text.split(',').filter(|p| !p.is_empty()) {
            let (key, value) = part
                .split_once('=')
                .with_context(|| format!("--model-error: {part:?} is not KEY=VALUE"))?;
            let v: f64 = value
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite() && *v > 0.0)
                .with_context(|| {
                    format!("--model-error: {key} = {value:?} must be a number above 0")
                })?;
            match key {
                "inertia" => m.inertia = v,
                "friction" => m.friction = v,
                _ => bail!("--model-error: unknown key {key:?} (the keys: inertia, friction)"),
            }
        }
        Ok(m)
    }

    /// Applies the error to `cfg`: the plant's bodies scaled by 1/inertia,
    /// the law's friction model by `friction`.
    fn apply(self, cfg: &mut Config) {
        cfg.model.body_scale /= self.inertia;
        cfg.controller.noilc_friction_scale *= self.friction;
    }
}

/// One trial of one law, as `compare.json` holds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComparedTrial {
    /// Trial number, from 1.
    pub trial: u32,
    /// max|e| per joint (rad).
    pub max_abs_e: Vec<f64>,
    /// RMS e per joint (rad).
    pub rms_e: Vec<f64>,
    /// The law's between-trials step after this trial (ms).
    pub between_trials_ms: f64,
}

/// One law's curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComparedLaw {
    /// The name given in `--laws`.
    pub law: String,
    /// Largest |tau| per joint over the run (N m).
    pub max_abs_tau: Vec<f64>,
    /// Ticks whose torque was saturated at `plant.torque-limit`.
    pub saturated_ticks: u64,
    /// Every trial.
    pub trials: Vec<ComparedTrial>,
}

/// `compare.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// The robot (`--robot`, or the configuration's).
    pub robot: String,
    /// The controller's model error.
    pub model_error: ModelError,
    /// The laws, in `--laws` order.
    pub laws: Vec<ComparedLaw>,
}

/// The configuration of one `--laws` entry.
fn law_config(base: &Config, name: &str) -> anyhow::Result<Config> {
    let mut cfg = base.clone();
    match name {
        "paper" | "robust" => {
            cfg.controller.law = loop_core::config::LawName("do-ilc".into());
            cfg.controller.learning = match name {
                "paper" => LearningMode::Paper,
                _ => LearningMode::Robust,
            };
        }
        other => cfg.controller.law = loop_core::config::LawName(other.into()),
    }
    cfg.validate()?;
    ilc::laws::check(&cfg).with_context(|| format!("--laws {name}"))?;
    Ok(cfg)
}

/// Runs `bench learn-compare`.
pub fn run(args: &LearnCompareArgs) -> anyhow::Result<()> {
    let mut base = args.trials.load(&[])?;
    base.validate()?;
    if base.task.trials == 0 {
        bail!("bench learn-compare needs a finite task.trials: give --trials N");
    }
    let model_error = match &args.model_error {
        Some(t) => ModelError::parse(t)?,
        None => ModelError::parse("")?,
    };
    model_error.apply(&mut base);
    let configs = args
        .laws
        .iter()
        .map(|name| law_config(&base, name).map(|c| (name.clone(), c)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let out = args.trials.out_dir("learn-compare")?;
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(configs.len());
    println!(
        "learn-compare: {} laws x {} trials of {} ticks, {workers} at a time",
        configs.len(),
        base.task.trials,
        base.ticks_per_trial()
    );
    let laws = run_all(&configs, workers)?;
    let comparison = Comparison {
        robot: robot_name(args, &base),
        model_error,
        laws,
    };
    write_outputs(&comparison, &out, !args.no_plots)
}

/// Runs every law, `workers` at a time, each on its own thread.
fn run_all(configs: &[(String, Config)], workers: usize) -> anyhow::Result<Vec<ComparedLaw>> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<anyhow::Result<ComparedLaw>>>> =
        Mutex::new(configs.iter().map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some((name, cfg)) = configs.get(i) else {
                    break;
                };
                let r = on_arm(cfg, OneLaw { name, cfg })
                    .map_err(anyhow::Error::from)
                    .and_then(|r| r);
                results.lock().expect("no worker panics")[i] = Some(r);
            });
        }
    });
    results
        .into_inner()
        .expect("no worker panics")
        .into_iter()
        .map(|r| r.expect("every law ran"))
        .collect()
}

/// One law's offline run.
struct OneLaw<'a> {
    name: &'a str,
    cfg: &'a Config,
}

impl OnArm for OneLaw<'_> {
    type Output = anyhow::Result<ComparedLaw>;

    fn run<const N: usize, A: SimulatedArm<N>, M: LawModel<N>>(
        self,
        arm: A,
        model: M,
    ) -> anyhow::Result<ComparedLaw> {
        let trials = self.cfg.task.trials;
        let every = (trials / 10).max(1);
        let name = self.name;
        let result = run_lockstep_of(
            self.cfg,
            arm,
            model,
            Resume::<N>::fresh(self.cfg),
            &FaultPattern::default(),
            |m: &TrialMetrics<N>| {
                if m.trial.is_multiple_of(every) || m.trial == trials {
                    eprintln!("learn-compare: {name}: trial {}/{trials}", m.trial);
                }
            },
        )
        .with_context(|| format!("{name}: the plant refused to integrate"))?;
        let trials = result
            .metrics
            .iter()
            .zip(&result.between_trials_ns)
            .map(|(m, ns)| ComparedTrial {
                trial: m.trial,
                max_abs_e: m.max_abs_e.to_vec(),
                rms_e: m.rms_e.to_vec(),
                between_trials_ms: *ns as f64 / 1e6,
            })
            .collect();
        Ok(ComparedLaw {
            law: name.to_string(),
            max_abs_tau: result.max_abs_tau.to_vec(),
            saturated_ticks: result.saturated,
            trials,
        })
    }
}

fn robot_name(args: &LearnCompareArgs, cfg: &Config) -> String {
    match (&args.trials.config.robot, cfg.robot.urdf.is_empty()) {
        (Some(r), _) => r.clone(),
        (None, true) => "puma560-3".into(),
        (None, false) => cfg.robot.urdf.clone(),
    }
}

/// The first trial whose max|e| is at or below `target` on every joint.
pub fn trials_to(law: &ComparedLaw, target: &[f64]) -> Option<u32> {
    law.trials
        .iter()
        .find(|t| t.max_abs_e.iter().zip(target).all(|(e, g)| e <= g))
        .map(|t| t.trial)
}

/// The paper law's max|e| at trial 40 in this comparison, if it ran that far.
pub fn paper_trial_40(c: &Comparison) -> Option<Vec<f64>> {
    let paper = c.laws.iter().find(|l| l.law == "paper")?;
    paper.trials.get(39).map(|t| t.max_abs_e.clone())
}

/// The Markdown table: per law, the trials to the paper's trial-40 error
/// and to 1e-3 rad, and its first, best and last trials.
pub fn markdown(c: &Comparison) -> String {
    let target = paper_trial_40(c);
    let fmt = |v: &[f64]| {
        let s: Vec<String> = v.iter().map(|x| format!("{x:.2e}")).collect();
        format!("({})", s.join(", "))
    };
    let mut s = format!(
        "# Learning compared: {}\n\nModel error: inertia x{}, friction x{}. max|e| in rad, per joint.\n\n",
        c.robot, c.model_error.inertia, c.model_error.friction
    );
    match &target {
        Some(t) => s += &format!("The paper law's trial 40 in this run: {}.\n\n", fmt(t)),
        None => s += "The paper law did not run to trial 40 here: no trial-40 target.\n\n",
    }
    s += "| law | trial 1 | trials to the paper's trial 40 | trials to 1e-3 rad | last trial | max between-trials (ms) | saturated ticks |\n";
    s += "|---|---|---|---|---|---|---|\n";
    for law in &c.laws {
        let joints = law.trials.first().map_or(0, |t| t.max_abs_e.len());
        let to = |t: Option<u32>| t.map_or("not reached".to_string(), |k| k.to_string());
        let paper = match &target {
            Some(t) => to(trials_to(law, t)),
            None => "n/a".into(),
        };
        let (first, last) = (law.trials.first(), law.trials.last());
        let slowest = law
            .trials
            .iter()
            .map(|t| t.between_trials_ms)
            .fold(0.0, f64::max);
        s += &format!(
            "| {} | {} | {} | {} | {}: {} | {:.3} | {} |\n",
            law.law,
            first.map_or(String::new(), |t| fmt(&t.max_abs_e)),
            paper,
            to(trials_to(law, &vec![1e-3; joints])),
            last.map_or(0, |t| t.trial),
            last.map_or(String::new(), |t| fmt(&t.max_abs_e)),
            slowest,
            law.saturated_ticks
        );
    }
    s
}

fn write_outputs(c: &Comparison, out: &Path, plots: bool) -> anyhow::Result<()> {
    let json = out.join("compare.json");
    loop_platform::fsutil::write_atomic(&json, serde_json::to_string_pretty(c)?.as_bytes())
        .context("writing compare.json")?;
    let md = out.join("compare.md");
    let table = markdown(c);
    loop_platform::fsutil::write_atomic(&md, table.as_bytes()).context("writing compare.md")?;
    print!("{table}");
    let mut wrote = vec![json.display().to_string(), md.display().to_string()];
    if plots {
        let png = out.join("max-e.png");
        plot(c, &png)?;
        wrote.push(png.display().to_string());
    }
    println!("wrote {}", wrote.join(", "));
    Ok(())
}

/// max|e| against trial on log scales, one panel per joint, a line per law.
fn plot(c: &Comparison, path: &Path) -> anyhow::Result<()> {
    let joints = c
        .laws
        .first()
        .and_then(|l| l.trials.first())
        .map_or(0, |t| t.max_abs_e.len());
    let lines: Vec<Vec<Vec<(f64, f64)>>> = (0..joints)
        .map(|j| {
            c.laws
                .iter()
                .map(|l| {
                    l.trials
                        .iter()
                        .map(|t| (f64::from(t.trial), t.max_abs_e[j].max(1e-12)))
                        .collect()
                })
                .collect()
        })
        .collect();
    let titles: Vec<String> = (0..joints).map(|j| format!("joint {}", j + 1)).collect();
    let panels: Vec<Panel> = (0..joints)
        .map(|j| Panel {
            title: &titles[j],
            x_label: "trial",
            y_label: "max |e| (rad)",
            log_y: true,
            log_x: false,
            series: c
                .laws
                .iter()
                .enumerate()
                .map(|(i, l)| Series {
                    label: &l.law,
                    color: PALETTE[i % PALETTE.len()],
                    points: &lines[j][i],
                    dashed: i >= PALETTE.len(),
                })
                .collect(),
        })
        .collect();
    let cols = joints.clamp(1, 3);
    let rows = joints.div_ceil(cols).max(1);
    draw_grid(
        path,
        (520 * cols as u32, 380 * rows as u32),
        rows,
        cols,
        &panels,
    )?;
    Ok(())
}
