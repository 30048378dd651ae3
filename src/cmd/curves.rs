//! Learning curves of a training run as a PNG beside its checkpoint.

use std::path::{Path, PathBuf};

use gentrack_plot::{Chart, Series};
use gentrack_records::TrackerIteration;

/// Draws `<out>.curves.png` from the run's per-iteration records.
pub fn write_learning_curves(history: &[TrackerIteration], out: &Path) -> anyhow::Result<PathBuf> {
    let mut path = out.as_os_str().to_owned();
    path.push(".curves.png");
    let path = PathBuf::from(path);
    let panel = |title: &str, read: fn(&TrackerIteration) -> Option<f64>| Series {
        title: title.to_owned(),
        points: history
            .iter()
            .filter_map(|r| Some((r.total_env_steps as f64, read(r)?)))
            .collect(),
    };
    let chart = Chart {
        title: format!("tracker training: {}", out.display()),
        x_label: "environment steps".into(),
        columns: 3,
        series: vec![
            panel("mean episode return", |r| r.ppo.mean_episode_return),
            panel("mean episode length (steps)", |r| r.ppo.mean_episode_length),
            panel("mean reward per step", |r| Some(r.ppo.mean_step_reward)),
            panel("KL", |r| Some(r.ppo.kl)),
            panel("learning rate", |r| Some(r.ppo.learning_rate)),
            panel("mean action std", |r| Some(r.ppo.mean_std)),
            panel("value loss", |r| Some(r.ppo.value_loss)),
            panel("entropy", |r| Some(r.ppo.entropy)),
            panel("env steps per second", |r| Some(r.env_steps_per_s)),
        ],
    };
    if !chart.write_png(&path)? {
        eprintln!(
            "warning: no TrueType font found ({}): {} has no text",
            gentrack_plot::FONT_CANDIDATES.join(", "),
            path.display()
        );
    }
    Ok(path)
}
