//! The paper's directional claims, each put to the branch's runs: which row is claimed better on
//! which measure, the paper's numbers, ours (mean ± sd over the seeds each row ran), and a plain
//! verdict.
//!
//! A claim compares two arms of the tables (GenTrack against T_0/G_0, a control or an ablation)
//! on one measure of the final evaluation. The paper's numbers come from its text and tables
//! (`../shared/paper/gentrack.tex`, SPEC.md section 9): its main rows are the SONIC branch's, its
//! ablation panels ProtoMotions'. Other data, simulator and scale: only the direction is put to
//! the test, never the size.

use std::collections::BTreeMap;
use std::path::Path;

use gentrack_eval::final_eval::FinalRow;
use gentrack_node::config::{Judge, Objective, PoolSource, Reward, TrackerReferences, Updates};
use serde::Serialize;

use super::{Finals, Run};

/// A row of the tables, by what its run changes (every run of the same arm is a seed of it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Arm {
    /// T_0 and G_0: the no-update row, or the report's baselines where no such run exists.
    NoUpdate,
    TrackerOnly,
    GeneratorOnly,
    GenTrack,
    ReferenceOnly,
    FrozenG0Replay,
    FinalGReplay,
    NoExecReward,
    SuccessReward,
    CurrentJudge,
    RwSft,
    Dpo,
    FilteredSft,
    StrongJudge,
    NoKl,
    NoRehearsal,
    NoAnchors,
}

impl Arm {
    pub fn name(self) -> &'static str {
        match self {
            Arm::NoUpdate => "T_0 / G_0",
            Arm::TrackerOnly => "tracker only",
            Arm::GeneratorOnly => "generator only",
            Arm::GenTrack => "GenTrack",
            Arm::ReferenceOnly => "reference-only",
            Arm::FrozenG0Replay => "frozen-G_0 replay",
            Arm::FinalGReplay => "final-G replay",
            Arm::NoExecReward => "w/o exec. reward",
            Arm::SuccessReward => "success only",
            Arm::CurrentJudge => "current judge",
            Arm::RwSft => "RW-SFT",
            Arm::Dpo => "Diffusion-DPO",
            Arm::FilteredSft => "tracker-filtered SFT",
            Arm::StrongJudge => "frozen strong judge",
            Arm::NoKl => "w/o KL",
            Arm::NoRehearsal => "w/o rehearsal",
            Arm::NoAnchors => "w/o both anchors",
        }
    }

    /// The arm of a run, from its loop's settings (`g0`: the branch's starting generator);
    /// `None` for a variant no claim is about (a FlowGRPO window of steps).
    /// A run that starts from another generator is a row only as final-G replay.
    pub(crate) fn of(run: &Run, g0: &Path) -> Option<Arm> {
        let l = run.loop_settings();
        if l.grpo.sde_window != 0 {
            return None;
        }
        let replays_bank = l.updates == Updates::Tracker && l.generated_pool == PoolSource::Bank;
        if l.generator != g0 && !replays_bank {
            return None;
        }
        let (kl, rehearsal) = (l.grpo.kl_weight > 0.0, l.grpo.rehearse_every > 0);
        Some(match l.updates {
            Updates::None => Arm::NoUpdate,
            Updates::Tracker if l.tracker_references == TrackerReferences::Base => {
                Arm::ReferenceOnly
            }
            Updates::Tracker if l.generated_pool == PoolSource::Bank && l.generator != g0 => {
                Arm::FinalGReplay
            }
            Updates::Tracker if l.generated_pool == PoolSource::Bank => Arm::FrozenG0Replay,
            Updates::Tracker => Arm::TrackerOnly,
            Updates::Generator if l.judge == Judge::Frozen => Arm::StrongJudge,
            Updates::Generator if l.objective == Objective::FilteredSft => Arm::FilteredSft,
            Updates::Generator => Arm::GeneratorOnly,
            Updates::Both => match (l.reward, l.judge, l.objective, kl, rehearsal) {
                (Reward::None, ..) => Arm::NoExecReward,
                (Reward::Success, ..) => Arm::SuccessReward,
                (_, Judge::Current, ..) => Arm::CurrentJudge,
                (_, _, Objective::RwSft, ..) => Arm::RwSft,
                (_, _, Objective::Dpo, ..) => Arm::Dpo,
                (_, _, Objective::FilteredSft, ..) => Arm::FilteredSft,
                (.., false, false) => Arm::NoAnchors,
                (.., false, true) => Arm::NoKl,
                (.., true, false) => Arm::NoRehearsal,
                _ => Arm::GenTrack,
            },
        })
    }

    /// The paper's ablation panel the arm is a row of; `None` for the tracker controls.
    pub fn panel(self) -> Option<Panel> {
        Some(match self {
            NoUpdate | TrackerOnly | GeneratorOnly | GenTrack => Panel::UpdateDirections,
            NoExecReward | SuccessReward | CurrentJudge | RwSft | Dpo | FilteredSft
            | StrongJudge => Panel::FeedbackAndObjective,
            NoKl | NoRehearsal | NoAnchors => Panel::Retention,
            ReferenceOnly | FrozenG0Replay | FinalGReplay => return None,
        })
    }
}

/// The paper's three ablation panels, each with GenTrack's row for reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Panel {
    UpdateDirections,
    FeedbackAndObjective,
    Retention,
}

impl Panel {
    pub const ALL: [Panel; 3] = [
        Panel::UpdateDirections,
        Panel::FeedbackAndObjective,
        Panel::Retention,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Panel::UpdateDirections => "update directions",
            Panel::FeedbackAndObjective => "feedback and objective",
            Panel::Retention => "retention",
        }
    }
}

/// A measure of the final evaluation a claim is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Measure {
    /// The tracker's success rate over every test split's cases (%).
    TrackerSr,
    TrackerMpjpe,
    /// The generator's motions the fixed executor completes without a fall (%).
    Succ,
    EKey,
    EJoint,
    R1,
    Fid,
    Diversity,
}

impl Measure {
    pub fn name(self) -> &'static str {
        match self {
            Measure::TrackerSr => "tracker SR, all test splits (%)",
            Measure::TrackerMpjpe => "tracker MPJPE (mm)",
            Measure::Succ => "generator Succ (%)",
            Measure::EKey => "generator E_key (m)",
            Measure::EJoint => "generator E_joint (rad)",
            Measure::R1 => "generator R@1",
            Measure::Fid => "generator FID",
            Measure::Diversity => "generator diversity",
        }
    }

    fn higher_is_better(self) -> bool {
        matches!(
            self,
            Measure::TrackerSr | Measure::Succ | Measure::R1 | Measure::Diversity
        )
    }

    fn digits(self) -> usize {
        match self {
            Measure::TrackerSr | Measure::TrackerMpjpe | Measure::Succ => 1,
            Measure::Fid => 4,
            _ => 3,
        }
    }

    fn read(self, f: &FinalRow) -> Option<f64> {
        let g = &f.generator;
        match self {
            Measure::TrackerSr => (f.tracker.all.cases > 0).then_some(f.tracker.all.sr_percent),
            Measure::TrackerMpjpe => (f.tracker.all.cases > 0).then_some(f.tracker.all.mpjpe_mm),
            Measure::Succ => g.succ_percent,
            Measure::EKey => g.e_key_m,
            Measure::EJoint => g.e_joint_rad,
            Measure::R1 => g.r_precision_top1,
            Measure::Fid => g.fid,
            Measure::Diversity => g.diversity,
        }
    }
}

/// One directional claim: `better` beats `worse` on `measure`.
#[derive(Debug, Clone, Copy)]
pub struct Claim {
    pub text: &'static str,
    /// Where the paper says it, and its numbers (better arm's, then worse arm's).
    pub paper: &'static str,
    pub better: Arm,
    pub worse: Arm,
    pub measure: Measure,
}

const fn claim(
    text: &'static str,
    paper: &'static str,
    better: Arm,
    worse: Arm,
    measure: Measure,
) -> Claim {
    Claim {
        text,
        paper,
        better,
        worse,
        measure,
    }
}

use Arm::*;
use Measure::*;

/// The paper's directional claims (results and ablation sections, the supplement's control
/// experiments).
pub const CLAIMS: &[Claim] = &[
    claim(
        "GenTrack post-training raises the tracker's success",
        "SONIC SR 90.0/79.7/48.0 vs 85.0/79.0/47.2 (LAFAN1/AMASS-test/Wild)",
        GenTrack,
        NoUpdate,
        TrackerSr,
    ),
    claim(
        "GenTrack lowers the tracker's MPJPE",
        "SONIC 124.1 vs 126.2 mm",
        GenTrack,
        NoUpdate,
        TrackerMpjpe,
    ),
    claim(
        "online co-training beats frozen-G_0 replay on success",
        "SONIC SR 90.0/79.7/48.0 vs 85.0/78.3/45.5",
        GenTrack,
        FrozenG0Replay,
        TrackerSr,
    ),
    claim(
        "online co-training beats frozen-G_0 replay on MPJPE",
        "SONIC 124.1 vs 133.3 mm",
        GenTrack,
        FrozenG0Replay,
        TrackerMpjpe,
    ),
    claim(
        "the final generated pool alone does not reproduce the online run",
        "final-G replay below the online SONIC row on every measure (Table 1)",
        GenTrack,
        FinalGReplay,
        TrackerSr,
    ),
    claim(
        "more tracker updates on reference data alone do not reproduce it",
        "reference-only continuation does not reproduce the cross-split pattern",
        GenTrack,
        ReferenceOnly,
        TrackerSr,
    ),
    claim(
        "the current trainee as sole judge lowers the tracker's success",
        "ProtoMotions SR 75.0/81.2/47.3 vs 74.8/79.6/46.4",
        GenTrack,
        CurrentJudge,
        TrackerSr,
    ),
    claim(
        "GenTrack raises the generator's execution success",
        "frozen-SONIC Succ 94.43 vs 92.58",
        GenTrack,
        NoUpdate,
        Succ,
    ),
    claim(
        "GenTrack lowers the generator's key-body error",
        "E_key 0.325 vs 0.410 m",
        GenTrack,
        NoUpdate,
        EKey,
    ),
    claim(
        "GenTrack keeps (raises) text retrieval",
        "R@1 0.783 vs 0.774",
        GenTrack,
        NoUpdate,
        R1,
    ),
    claim(
        "GenTrack keeps (lowers) FID",
        "FID 0.020 vs 0.023",
        GenTrack,
        NoUpdate,
        Fid,
    ),
    claim(
        "generator-only alignment raises execution success",
        "Succ 93.95 vs 92.58",
        GeneratorOnly,
        NoUpdate,
        Succ,
    ),
    claim(
        "generator-only alignment lowers E_key",
        "E_key 0.381 vs 0.410 m",
        GeneratorOnly,
        NoUpdate,
        EKey,
    ),
    claim(
        "bidirectional adaptation adds success beyond generator-only",
        "SONIC Succ 94.43 vs 93.95",
        GenTrack,
        GeneratorOnly,
        Succ,
    ),
    claim(
        "bidirectional adaptation adds key-body fidelity beyond generator-only",
        "SONIC E_key 0.325 vs 0.381 m",
        GenTrack,
        GeneratorOnly,
        EKey,
    ),
    claim(
        "tracker-filtered SFT reaches the highest nominal success",
        "Succ 96.97 vs 94.43",
        FilteredSft,
        GenTrack,
        Succ,
    ),
    claim(
        "but tracker-filtered SFT loses text retrieval",
        "R@1 0.783 vs 0.771",
        GenTrack,
        FilteredSft,
        R1,
    ),
    claim(
        "and tracker-filtered SFT raises FID",
        "FID 0.020 vs 0.028",
        GenTrack,
        FilteredSft,
        Fid,
    ),
    claim(
        "a frozen strong judge gives less success than the online loop",
        "Succ 94.43 vs 90.92",
        GenTrack,
        StrongJudge,
        Succ,
    ),
    claim(
        "a frozen strong judge loses text retrieval",
        "R@1 0.783 vs 0.767",
        GenTrack,
        StrongJudge,
        R1,
    ),
    claim(
        "a frozen strong judge raises FID",
        "FID 0.020 vs 0.027",
        GenTrack,
        StrongJudge,
        Fid,
    ),
    claim(
        "without the execution reward, success drops",
        "Succ 93.55 vs 92.71",
        GenTrack,
        NoExecReward,
        Succ,
    ),
    claim(
        "without the execution reward, FID rises",
        "FID 0.020 vs 0.024",
        GenTrack,
        NoExecReward,
        Fid,
    ),
    claim(
        "the dense score beats success-only feedback",
        "Succ 93.55 vs 93.12",
        GenTrack,
        SuccessReward,
        Succ,
    ),
    claim(
        "the current judge degrades key-body error",
        "E_key 0.399 vs 0.412 m",
        GenTrack,
        CurrentJudge,
        EKey,
    ),
    claim(
        "reward-weighted SFT reaches higher raw success",
        "Succ 94.10 vs 93.55",
        RwSft,
        GenTrack,
        Succ,
    ),
    claim(
        "but reward-weighted SFT loses text retrieval",
        "R@1 0.782 vs 0.769",
        GenTrack,
        RwSft,
        R1,
    ),
    claim(
        "and reward-weighted SFT raises FID",
        "FID 0.020 vs 0.029",
        GenTrack,
        RwSft,
        Fid,
    ),
    claim(
        "FlowGRPO beats Diffusion-DPO on success",
        "Succ 93.55 vs 93.36",
        GenTrack,
        Dpo,
        Succ,
    ),
    claim(
        "FlowGRPO beats Diffusion-DPO on text retrieval",
        "R@1 0.782 vs 0.776",
        GenTrack,
        Dpo,
        R1,
    ),
    claim(
        "removing the KL anchor raises raw success",
        "Succ 93.84 vs 93.55",
        NoKl,
        GenTrack,
        Succ,
    ),
    claim(
        "removing the KL anchor loses text retrieval",
        "R@1 0.782 vs 0.773",
        GenTrack,
        NoKl,
        R1,
    ),
    claim(
        "removing the KL anchor raises FID",
        "FID 0.020 vs 0.028",
        GenTrack,
        NoKl,
        Fid,
    ),
    claim(
        "removing the rehearsal anchor raises raw success",
        "Succ 94.07 vs 93.55",
        NoRehearsal,
        GenTrack,
        Succ,
    ),
    claim(
        "removing the rehearsal anchor loses text retrieval",
        "R@1 0.782 vs 0.768",
        GenTrack,
        NoRehearsal,
        R1,
    ),
    claim(
        "removing the rehearsal anchor raises FID",
        "FID 0.020 vs 0.034",
        GenTrack,
        NoRehearsal,
        Fid,
    ),
    claim(
        "removing both anchors raises raw success most",
        "Succ 94.62 vs 93.55",
        NoAnchors,
        GenTrack,
        Succ,
    ),
    claim(
        "removing both anchors loses text retrieval most",
        "R@1 0.773 (w/o KL) vs 0.749",
        NoKl,
        NoAnchors,
        R1,
    ),
    claim(
        "removing both anchors lowers diversity",
        "diversity 36.373 vs 34.684",
        GenTrack,
        NoAnchors,
        Diversity,
    ),
];

/// What the runs of one arm measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Side {
    pub arm: Arm,
    /// The runs measured (or `baselines` for T_0/G_0 without a no-update run).
    pub runs: Vec<String>,
    pub values: Vec<f64>,
}

impl Side {
    fn mean(&self) -> f64 {
        mean(&self.values)
    }

    fn sd(&self) -> Option<f64> {
        sample_sd(&self.values)
    }

    fn cell(&self, digits: usize) -> String {
        if self.values.is_empty() {
            return "-".into();
        }
        match self.sd() {
            Some(sd) => format!(
                "{:.digits$} ± {sd:.digits$} (n = {})",
                self.mean(),
                self.values.len()
            ),
            None => format!("{:.digits$} (one seed)", self.mean()),
        }
    }
}

/// A claim's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    /// The claimed direction, by more than the seeds' noise (or on one seed each).
    Reproduced,
    /// The other direction, by more than the noise.
    NotReproduced,
    /// A difference within twice its standard error over the seeds (of the sides that ran
    /// several).
    WithinNoise,
    /// Both arms measured the same.
    NoDifference,
    /// A row or a measure is missing ([`Verdict::why`]).
    NotMeasurable,
}

impl Outcome {
    fn words(self) -> &'static str {
        match self {
            Outcome::Reproduced => "reproduced",
            Outcome::NotReproduced => "not reproduced",
            Outcome::WithinNoise => "within seed noise",
            Outcome::NoDifference => "no difference",
            Outcome::NotMeasurable => "not measurable here",
        }
    }
}

/// A claim put to the runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    pub claim: &'static str,
    pub paper: &'static str,
    pub measure: Measure,
    pub better: Side,
    pub worse: Side,
    /// The claimed arm's advantage, signed so that positive is the claimed direction.
    pub advantage: Option<f64>,
    pub outcome: Outcome,
    /// Why not measurable, or what the verdict rests on.
    pub why: String,
}

/// `claim` judged from each arm's measured values.
pub fn judge(claim: &Claim, better: Side, worse: Side) -> Verdict {
    let missing: Vec<&str> = [&better, &worse]
        .iter()
        .filter(|s| s.values.is_empty())
        .map(|s| s.arm.name())
        .collect();
    let mut v = Verdict {
        claim: claim.text,
        paper: claim.paper,
        measure: claim.measure,
        advantage: None,
        outcome: Outcome::NotMeasurable,
        why: String::new(),
        better,
        worse,
    };
    if !missing.is_empty() {
        v.why = format!(
            "no {} of {} measured",
            claim.measure.name(),
            missing.join(" or ")
        );
        return v;
    }
    let sign = if claim.measure.higher_is_better() {
        1.0
    } else {
        -1.0
    };
    let advantage = sign * (v.better.mean() - v.worse.mean());
    v.advantage = Some(advantage);
    // The standard error of the difference from the sides that ran several seeds (a side of
    // one is taken as fixed: T_0 and G_0 measure the same for every seed).
    let variances: Vec<f64> = [&v.better, &v.worse]
        .iter()
        .filter_map(|s| Some(s.sd()?.powi(2) / s.values.len() as f64))
        .collect();
    let se = (!variances.is_empty()).then(|| variances.iter().sum::<f64>().sqrt());
    (v.outcome, v.why) = if advantage == 0.0 {
        (Outcome::NoDifference, "equal means".to_owned())
    // Success rates are counts over the same prompts, so a difference can equal twice its
    // standard error exactly (one seed of three a case apart); rounding must not tip it over.
    } else if let Some(se) = se.filter(|se| advantage.abs() <= 2.0 * se * (1.0 + 1e-9)) {
        (
            Outcome::WithinNoise,
            format!("difference within 2 standard errors ({:.4})", 2.0 * se),
        )
    } else if advantage > 0.0 {
        (Outcome::Reproduced, noise_words(se))
    } else {
        (Outcome::NotReproduced, noise_words(se))
    };
    v
}

/// The mean of the seeds' values (0 for none, where the tables print `-` instead).
pub(crate) fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len().max(1) as f64
}

/// The sample standard deviation (none under two values): the spread of seeds wherever the
/// report gives one, so the verdicts and the seeds table agree.
pub(crate) fn sample_sd(xs: &[f64]) -> Option<f64> {
    let n = xs.len();
    (n >= 2).then(|| {
        let m = mean(xs);
        (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    })
}

fn noise_words(se: Option<f64>) -> String {
    match se {
        Some(se) => format!("beyond 2 standard errors ({:.4})", 2.0 * se),
        None => "one seed a side: the seeds' noise is not measured".into(),
    }
}

/// Every claim put to a branch's measured runs (`g0`: its starting generator). T_0 and G_0
/// come from the no-update runs where there are some, else from the report's baselines.
pub(crate) fn verdicts(runs: &[Run], finals: &Finals, g0: &Path) -> Vec<Verdict> {
    let mut arms: BTreeMap<Arm, Vec<(&str, &FinalRow)>> = BTreeMap::new();
    for r in runs {
        if let (Some(f), Some(arm)) = (finals.run(&r.name), Arm::of(r, g0)) {
            arms.entry(arm).or_default().push((&r.name, f));
        }
    }
    let baseline = match (&finals.baselines.t0, &finals.baselines.g0) {
        (Some(t), Some(g)) => Some(FinalRow {
            tracker: t.clone(),
            generator: g.clone(),
        }),
        _ => None,
    };
    let side = |arm: Arm, measure: Measure| -> Side {
        let members: Vec<(&str, &FinalRow)> = match (arms.get(&arm), &baseline) {
            (Some(m), _) => m.clone(),
            (None, Some(b)) if arm == Arm::NoUpdate => vec![("baselines", b)],
            _ => Vec::new(),
        };
        let measured: Vec<(&str, f64)> = members
            .iter()
            .filter_map(|(n, f)| Some((*n, measure.read(f)?)))
            .collect();
        Side {
            arm,
            runs: measured.iter().map(|(n, _)| (*n).to_owned()).collect(),
            values: measured.iter().map(|(_, x)| *x).collect(),
        }
    };
    CLAIMS
        .iter()
        .map(|c| judge(c, side(c.better, c.measure), side(c.worse, c.measure)))
        .collect()
}

/// The verdict table, in Markdown.
pub fn markdown(verdicts: &[Verdict]) -> String {
    let mut s = String::from(
        "\n### The paper's claims\n\nEach claim of the paper's results and ablations as a direction \
         between two rows on one measure of the final evaluation: the paper's numbers (its main \
         rows SONIC's, its ablation panels ProtoMotions'), ours as mean ± sample sd over the \
         seeds each row ran, the claimed row's advantage (positive: the claimed direction), and \
         the verdict. A difference within twice its standard error over the seeds (of the sides \
         that ran several; a side of one seed is taken as fixed) is called within seed noise; \
         with one seed a side the noise is not measured and the verdict is the direction \
         alone.\n\n| claim | measure | paper | claimed better | claimed worse | advantage | verdict |\n|---|---|---|---|---|---|---|\n",
    );
    for v in verdicts {
        let d = v.measure.digits();
        s += &format!(
            "| {} | {} | {} | {}: {} | {}: {} | {} | {} ({}) |\n",
            v.claim,
            v.measure.name(),
            v.paper,
            v.better.arm.name(),
            v.better.cell(d),
            v.worse.arm.name(),
            v.worse.cell(d),
            super::opt(v.advantage, d + 1),
            v.outcome.words(),
            v.why
        );
    }
    let count = |o: Outcome| verdicts.iter().filter(|v| v.outcome == o).count();
    s += &format!(
        "\n{} reproduced, {} not reproduced, {} within seed noise, {} no difference, {} not measurable here, of {} claims.\n",
        count(Outcome::Reproduced),
        count(Outcome::NotReproduced),
        count(Outcome::WithinNoise),
        count(Outcome::NoDifference),
        count(Outcome::NotMeasurable),
        verdicts.len()
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn side(arm: Arm, values: &[f64]) -> Side {
        Side {
            arm,
            runs: values.iter().map(|_| "run".to_owned()).collect(),
            values: values.to_vec(),
        }
    }

    fn claim_on(measure: Measure) -> Claim {
        claim("x", "y", GenTrack, NoUpdate, measure)
    }

    #[test]
    fn a_claim_is_judged_by_its_direction_and_the_seeds_noise() {
        let higher = claim_on(Succ);
        let v = judge(&higher, side(GenTrack, &[95.0]), side(NoUpdate, &[90.0]));
        assert_eq!((v.outcome, v.advantage), (Outcome::Reproduced, Some(5.0)));
        assert!(v.why.contains("one seed"), "{}", v.why);
        // Lower is better for an error: a higher error of the claimed arm is not reproduced.
        let lower = claim_on(EKey);
        let v = judge(&lower, side(GenTrack, &[0.5]), side(NoUpdate, &[0.4]));
        assert_eq!(v.outcome, Outcome::NotReproduced);
        assert!(v.advantage.unwrap() < 0.0);
        // Seeds: a 1-point difference with sd 2 on both sides is noise; 10 points is not.
        let noisy = judge(
            &higher,
            side(GenTrack, &[89.0, 91.0, 93.0]),
            side(NoUpdate, &[88.0, 90.0, 92.0]),
        );
        assert_eq!(noisy.outcome, Outcome::WithinNoise, "{noisy:?}");
        let clear = judge(
            &higher,
            side(GenTrack, &[99.0, 101.0, 103.0]),
            side(NoUpdate, &[88.0, 90.0, 92.0]),
        );
        assert_eq!(clear.outcome, Outcome::Reproduced);
        assert!(clear.why.contains("beyond"), "{}", clear.why);
        // Seeds on one side only: its standard error is the noise.
        let one_sided = judge(
            &higher,
            side(GenTrack, &[90.0, 92.0, 94.0]),
            side(NoUpdate, &[91.0]),
        );
        assert_eq!(one_sided.outcome, Outcome::WithinNoise, "{one_sided:?}");
        // A case of 256 apart on two seeds of three: the difference is exactly twice its
        // standard error, which is within the noise, whatever the rounding.
        let case = 100.0 / 256.0;
        let tie = judge(
            &higher,
            side(NoUpdate, &[98.046875, 98.046875 - case, 98.046875 - case]),
            side(GenTrack, &[98.046875]),
        );
        assert_eq!(tie.outcome, Outcome::WithinNoise, "{tie:?}");
        let same = judge(&higher, side(GenTrack, &[0.0]), side(NoUpdate, &[0.0]));
        assert_eq!(same.outcome, Outcome::NoDifference);
        let missing = judge(&higher, side(GenTrack, &[1.0]), side(NoUpdate, &[]));
        assert_eq!(missing.outcome, Outcome::NotMeasurable);
        assert!(missing.why.contains("T_0 / G_0"), "{}", missing.why);
        let table = markdown(&[v, noisy, missing]);
        assert!(table.contains("| generator E_key (m) |"), "{table}");
        // Each side's cell: the mean ± sample sd over its seeds, or its one seed's number.
        assert!(
            table.contains("| GenTrack: 91.0 ± 2.0 (n = 3) | T_0 / G_0: 90.0 ± 2.0 (n = 3) |"),
            "{table}"
        );
        assert!(
            table.contains("| GenTrack: 0.500 (one seed) | T_0 / G_0: 0.400 (one seed) |"),
            "{table}"
        );
        assert!(
            table.contains("1 not reproduced, 1 within seed noise"),
            "{table}"
        );
    }

    #[test]
    fn every_experiment_row_is_the_arm_it_is_named_for_in_both_branches() {
        use gentrack_node::config::SetConfig;
        let deploy = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../deploy");
        let main = SetConfig::read_recorded(&deploy.join("loop.toml")).unwrap();
        let g0 = main.cotrain.as_ref().unwrap().generator.clone();
        let rows = [
            ("no-update", NoUpdate),
            ("tracker-only", TrackerOnly),
            ("generator-only", GeneratorOnly),
            ("gentrack", GenTrack),
            ("reference-only", ReferenceOnly),
            ("frozen-g0-replay", FrozenG0Replay),
            ("final-g-replay", FinalGReplay),
            ("no-exec-reward", NoExecReward),
            ("success-reward", SuccessReward),
            ("current-judge", CurrentJudge),
            ("rw-sft", RwSft),
            ("dpo", Dpo),
            ("filtered-sft", FilteredSft),
            ("strong-judge", StrongJudge),
            ("no-kl", NoKl),
            ("no-rehearsal", NoRehearsal),
            ("no-anchors", NoAnchors),
        ];
        for (file, arm) in rows {
            for branch in ["", "released-"] {
                let path = deploy.join(format!("experiments/{branch}{file}.toml"));
                let run = Run {
                    name: format!("{branch}{file}"),
                    dir: PathBuf::new(),
                    config: SetConfig::read_recorded(&path).unwrap(),
                    rounds: Vec::new(),
                    generator: BTreeMap::new(),
                };
                assert_eq!(Arm::of(&run, &g0), Some(arm), "{}", path.display());
            }
        }
        // Filtered SFT rehearses nothing, yet is an objective control, not a retention ablation.
        assert_eq!(FilteredSft.panel(), Some(Panel::FeedbackAndObjective));
        assert_eq!(FrozenG0Replay.panel(), None);
    }

    #[test]
    fn every_claim_compares_two_different_rows() {
        for c in CLAIMS {
            assert_ne!(c.better, c.worse, "{}", c.text);
        }
        assert!(CLAIMS.len() >= 30);
    }
}
