//! Where a run's learning starts: fresh, or from the checkpoint, never
//! silently. A fresh start moves an old checkpoint aside, so that learned
//! data is never lost; a resume that has nothing left to do is refused.

use crate::args::ControllerArgs;
use crate::checkpoint;
use crate::log;
use ilc::law::LearningMemory;
use ilc::lockstep::Resume;
use loop_core::Config;
use loop_platform::clock;
use loop_transport::process::ProcessError;
use std::path::Path;

/// The learning this run starts from, by `--resume` and
/// `--resume-if-present`, with the checkpoint at `ck_path`.
pub(crate) fn starting_point<const N: usize>(
    args: &ControllerArgs,
    cfg: &Config,
    ck_path: &Path,
) -> Result<Resume<N>, ProcessError> {
    let quiet = args.quiet;
    let resume = args.resume || (args.resume_if_present && ck_path.exists());
    if resume {
        let p =
            checkpoint::load(ck_path, cfg).map_err(|e| ProcessError::Checkpoint(e.to_string()))?;
        if cfg.task.trials != 0 && p.completed_trials >= cfg.task.trials {
            return Err(ProcessError::Checkpoint(format!(
                "checkpoint {} already holds all {} trials; nothing to resume",
                ck_path.display(),
                cfg.task.trials
            )));
        }
        log(
            quiet,
            format!(
                "resuming from {}: {} trials learned, next trial {}",
                ck_path.display(),
                p.completed_trials,
                p.completed_trials + 1
            ),
        );
        Ok(Resume {
            first_trial: p.completed_trials + 1,
            memory: LearningMemory::from_sums(p.sums),
            supervisor: p.supervisor,
            best_memory: p.best_sums,
        })
    } else {
        if ck_path.exists() {
            // Learned data is never lost: move the old checkpoint aside.
            let stamp = clock::now_ns();
            let aside = ck_path.with_extension(format!("json.{stamp}.bak"));
            std::fs::rename(ck_path, &aside).map_err(|e| {
                ProcessError::Other(format!(
                    "cannot move the old checkpoint {} aside: {}",
                    ck_path.display(),
                    loop_platform::fsutil::io_reason(ck_path.parent().unwrap_or(ck_path), &e)
                ))
            })?;
            log(
                quiet,
                format!(
                    "starting fresh; the previous checkpoint was moved to {}",
                    aside.display()
                ),
            );
        }
        Ok(Resume::fresh(cfg))
    }
}
