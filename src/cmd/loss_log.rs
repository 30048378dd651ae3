//! What the corpus trainers (`train tmr`, `train generator`) share: every training item's caption
//! embeddings, and the loss log beside a checkpoint (`.metrics.jsonl` records and a `.curves.png`).

use std::path::{Path, PathBuf};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

use gentrack_corpus::Item;
use gentrack_plot::{Chart, Series};
use gentrack_records::{LossRecord, TrainRate};
use gentrack_rng::Noise;

/// The caption embeddings of a list of items: item `k` owns rows `first[k]..first[k + 1]`; the
/// encoder's per-token outputs beside them where asked for.
pub(crate) struct CaptionRows {
    embeddings: Vec<Vec<f32>>,
    tokens: Vec<Vec<f32>>,
    first: Vec<usize>,
}

impl CaptionRows {
    /// Pooled embeddings only.
    pub fn embed(corpus_dir: &Path, items: &[&Item]) -> anyhow::Result<CaptionRows> {
        CaptionRows::embed_with(corpus_dir, items, 0)
    }

    /// With each caption's first `token_rows` token outputs too (through the corpus's token
    /// cache; none for 0).
    pub fn embed_with(
        corpus_dir: &Path,
        items: &[&Item],
        token_rows: usize,
    ) -> anyhow::Result<CaptionRows> {
        let texts: Vec<&str> = items
            .iter()
            .flat_map(|i| i.captions.iter().map(String::as_str))
            .collect();
        let mut first = Vec::with_capacity(items.len() + 1);
        let mut row = 0;
        for item in items {
            first.push(row);
            row += item.captions.len();
        }
        first.push(row);
        let (embeddings, tokens) = gentrack_text::embed_cached_rows(
            &corpus_dir.join(gentrack_corpus::EMBEDDINGS),
            &texts,
            token_rows,
        )?
        .into_iter()
        .unzip();
        Ok(CaptionRows {
            embeddings,
            tokens,
            first,
        })
    }

    /// One of item `k`'s captions, drawn from `noise`: its row.
    pub fn pick(&self, k: usize, noise: &mut Noise) -> usize {
        let (a, b) = (self.first[k], self.first[k + 1]);
        a + noise.below(b - a)
    }

    /// Row `r`'s pooled embedding.
    pub fn pooled(&self, r: usize) -> &[f32] {
        &self.embeddings[r]
    }

    /// Row `r`'s token outputs (empty unless embedded with them).
    pub fn tokens(&self, r: usize) -> &[f32] {
        self.tokens.get(r).map_or(&[], |t| &t[..])
    }
}

fn sidecar(out: &Path, suffix: &str) -> PathBuf {
    let mut p = out.as_os_str().to_owned();
    p.push(suffix);
    PathBuf::from(p)
}

/// The loss log of a run: each record is the mean loss over the steps since the previous record,
/// with their rate; earlier stretches' records are kept, so a resumed run draws one curve.
pub(crate) struct LossLog {
    path: PathBuf,
    history: Vec<LossRecord>,
    sum: f64,
    count: usize,
    since: std::time::Instant,
    /// Items a step trains on, and what the rate counts.
    batch: usize,
    rate: fn(f64) -> TrainRate,
}

impl LossLog {
    /// The log beside `out`, with the records of earlier stretches (read strictly: a damaged
    /// log is an error naming its line, never a silently shorter curve).
    pub fn open(out: &Path, batch: usize, rate: fn(f64) -> TrainRate) -> anyhow::Result<LossLog> {
        let path = sidecar(out, ".metrics.jsonl");
        let history = gentrack_records::read_lines_if_present(&path)?;
        Ok(LossLog {
            path,
            history,
            sum: 0.0,
            count: 0,
            since: std::time::Instant::now(),
            batch,
            rate,
        })
    }

    pub fn add(&mut self, step: usize, loss: f32) -> anyhow::Result<()> {
        anyhow::ensure!(loss.is_finite(), "step {step}: the loss is {loss}");
        self.sum += f64::from(loss);
        self.count += 1;
        Ok(())
    }

    /// Records the steps since the last record (ending at `step`), rewriting the log
    /// atomically; returns their mean loss.
    pub fn record(&mut self, step: usize) -> anyhow::Result<f64> {
        let loss = self.sum / self.count.max(1) as f64;
        let rate = (self.count * self.batch) as f64 / self.since.elapsed().as_secs_f64().max(1e-9);
        // A resumed stretch replaces what an interrupted one recorded past its checkpoint.
        self.history.retain(|r| r.step < step);
        self.history.push(LossRecord {
            step,
            loss,
            rate: (self.rate)(rate),
        });
        gentrack_records::write_lines(&self.path, &self.history)?;
        (self.sum, self.count, self.since) = (0.0, 0, std::time::Instant::now());
        Ok(loss)
    }

    /// Draws every record as `<out>.curves.png`.
    pub fn write_curve(&self, out: &Path, title: &str, loss: &str) -> anyhow::Result<PathBuf> {
        let curve = sidecar(out, ".curves.png");
        Chart {
            title: format!("{title}: {}", out.display()),
            x_label: "optimiser steps".into(),
            columns: 1,
            series: vec![Series {
                title: format!("{loss} (mean since the previous record)"),
                points: self
                    .history
                    .iter()
                    .map(|r| (r.step as f64, r.loss))
                    .collect(),
            }],
        }
        .write_png(&curve)?;
        Ok(curve)
    }
}

/// Draws the curve and reports the run: one JSON object under `--json`, else a line.
#[allow(clippy::too_many_arguments)]
pub(crate) fn finish(
    log: &LossLog,
    out: &Path,
    what: &str,
    loss_name: &str,
    steps: usize,
    train_items: usize,
    loss: f64,
    wall_s: f64,
    update: gentrack_policy::Backend,
    json: bool,
) -> anyhow::Result<()> {
    let curve = log.write_curve(out, &format!("{what} training"), loss_name)?;
    if json {
        let report = serde_json::json!({
            "out": out.display().to_string(),
            "steps": steps,
            "train_items": train_items,
            "loss": loss,
            "wall_s": wall_s,
            "device": gentrack_policy::device_name(&gentrack_policy::candle_device()),
            "update": update.name(),
            "curves": curve.display().to_string(),
        });
        println!("{report}");
    } else {
        println!(
            "{what}: {steps} steps, loss {loss:.4}, {train_items} training items; wrote {} and {}",
            out.display(),
            curve.display()
        );
    }
    Ok(())
}

/// The corpus a command names (default `data/corpus`), with the fix in the error when it is missing.
pub(crate) fn load_corpus(
    arg: &Option<PathBuf>,
) -> anyhow::Result<(PathBuf, gentrack_corpus::Corpus)> {
    let dir = match arg {
        Some(p) => p.clone(),
        None => super::corpus::default_dir()?,
    };
    let corpus = gentrack_corpus::Corpus::load(&dir)
        .with_context(|| format!("{}: build it with `gentrack corpus build`", dir.display()))?;
    Ok((dir, corpus))
}

/// A progress bar over a run's steps, hidden under `--json`.
pub(crate) fn step_bar(what: &str, steps: usize, start: usize, hidden: bool) -> ProgressBar {
    if hidden {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(steps as u64).with_style(
        ProgressStyle::with_template(&format!(
            "{what} {{bar:30}} {{pos}}/{{len}} loss {{msg}} {{eta}}"
        ))
        .expect("valid template"),
    );
    bar.set_position(start as u64);
    bar
}
