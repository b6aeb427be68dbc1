//! The product's commands: `run` (the loop for real, with its observer,
//! recording, progress and trace break), `watch`, `offline`, `doctor` and `model`.

pub mod breaktrace;
pub mod doctor;
pub mod model;
pub mod observer;
pub mod offline;
pub mod progress;
pub mod recording;
pub mod run;
pub mod watch;
pub mod watch_tui;
