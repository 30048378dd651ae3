//! Learning curves of a training run as a PNG beside its checkpoint.

use std::path::{Path, PathBuf};

use gentrack_plot::{Chart, Series};
use serde_json::Value;

/// Draws `<out>.curves.png` from the run's per-iteration records.
pub fn write_learning_curves(history: &[Value], out: &Path) -> anyhow::Result<PathBuf> {
    let mut path = out.as_os_str().to_owned();
    path.push(".curves.png");
    let path = PathBuf::from(path);
    let panel = |title: &str, key: &str| Series {
        title: title.to_owned(),
        points: history
            .iter()
            .filter_map(|r| Some((r["total_env_steps"].as_f64()?, r[key].as_f64()?)))
            .collect(),
    };
    let chart = Chart {
        title: format!("tracker training: {}", out.display()),
        x_label: "environment steps".into(),
        columns: 3,
        series: vec![
            panel("mean episode return", "mean_episode_return"),
            panel("mean episode length (steps)", "mean_episode_length"),
            panel("mean reward per step", "mean_step_reward"),
            panel("KL", "kl"),
            panel("learning rate", "learning_rate"),
            panel("mean action std", "mean_std"),
            panel("value loss", "value_loss"),
            panel("entropy", "entropy"),
            panel("env steps per second", "env_steps_per_s"),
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
