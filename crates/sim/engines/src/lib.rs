//! The physics engines behind [`gentrack_sim::Engine`], chosen by name: what the command line, the
//! tracker and the actors use so that none of them names an engine crate.
//!
//! rapier (`gentrack-sim-rapier`) is always built; MuJoCo (`gentrack-sim-mujoco`) only with this
//! crate's `mujoco` feature, which links the registry's libmujoco. Asking for an engine that was
//! not built is an error that says how to build it, never a silent fallback.

use std::fmt;
use std::str::FromStr;

use gentrack_robot::Model;
use gentrack_sim::{Engine, SimConfig, SimError};
pub use gentrack_sim_rapier::{JointModel, RapierConfig};

/// An engine by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EngineKind {
    /// rapier3d, pure Rust: the default.
    Rapier,
    /// MuJoCo 3.17 through mujoco-rs: the reference.
    Mujoco,
}

impl EngineKind {
    pub const ALL: [EngineKind; 2] = [EngineKind::Rapier, EngineKind::Mujoco];

    pub fn name(self) -> &'static str {
        match self {
            EngineKind::Rapier => "rapier",
            EngineKind::Mujoco => gentrack_sim_mujoco::ENGINE_NAME,
        }
    }

    /// Whether this build carries the engine.
    pub fn is_built(self) -> bool {
        match self {
            EngineKind::Rapier => true,
            EngineKind::Mujoco => cfg!(feature = "mujoco"),
        }
    }
}

impl fmt::Display for EngineKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error("unknown engine `{0}`: expected rapier or mujoco")]
    Unknown(String),
    #[error(
        "this build has no MuJoCo engine: run deploy/setup.sh, then build with `--features mujoco`"
    )]
    NotBuilt,
    #[error(transparent)]
    Sim(#[from] SimError),
}

impl FromStr for EngineKind {
    type Err = EngineError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "rapier" | "rapier3d" => Ok(EngineKind::Rapier),
            "mujoco" => Ok(EngineKind::Mujoco),
            _ => Err(EngineError::Unknown(s.to_owned())),
        }
    }
}

/// Everything that picks and configures an engine.
#[derive(Debug, Clone, PartialEq)]
pub struct EngineSpec {
    pub kind: EngineKind,
    pub sim: SimConfig,
    /// Used by rapier only.
    pub rapier: RapierConfig,
}

impl EngineSpec {
    pub fn new(kind: EngineKind, sim: SimConfig) -> EngineSpec {
        EngineSpec {
            kind,
            sim,
            rapier: RapierConfig::default(),
        }
    }

    /// Builds the engine. rapier builds its robots from `model` (the URDF); MuJoCo from the
    /// registry MJCF that is `model`'s twin.
    pub fn build(&self, model: &Model) -> Result<Box<dyn Engine>, EngineError> {
        match self.kind {
            EngineKind::Rapier => Ok(Box::new(gentrack_sim_rapier::RapierEngine::with_config(
                model,
                self.sim.clone(),
                self.rapier.clone(),
            )?)),
            EngineKind::Mujoco => build_mujoco(&self.sim),
        }
    }

    /// The settings that matter for this engine, for reports.
    pub fn describe(&self) -> String {
        let sim = &self.sim;
        let common = format!(
            "dt {} s x {}, friction {}",
            sim.physics_dt, sim.decimation, sim.friction
        );
        match self.kind {
            EngineKind::Rapier if self.rapier.joints == JointModel::Tree => {
                let t = &self.rapier.tree;
                format!(
                    "{common}, Tree joints, at most {} sweeps to {} m/s, contact margin {} m, \
                     limit margin {} rad, Baumgarte {}",
                    t.max_sweeps, t.tolerance, t.contact_margin, t.limit_margin, t.baumgarte
                )
            }
            EngineKind::Rapier => format!(
                "{common}, {:?} joints, {} solver iterations",
                self.rapier.joints, self.rapier.solver_iterations
            ),
            EngineKind::Mujoco => format!("{common}, holosoma g1_29dof.xml"),
        }
    }
}

#[cfg(feature = "mujoco")]
fn build_mujoco(sim: &SimConfig) -> Result<Box<dyn Engine>, EngineError> {
    Ok(Box::new(gentrack_sim_mujoco::MujocoEngine::new(
        sim.clone(),
    )?))
}

#[cfg(not(feature = "mujoco"))]
fn build_mujoco(_sim: &SimConfig) -> Result<Box<dyn Engine>, EngineError> {
    Err(EngineError::NotBuilt)
}

/// Parses `rapier`, `mujoco` or `both` (every engine, built or not: asking for one not built
/// fails at [`EngineSpec::build`] with the reason).
pub fn parse_engines(s: &str) -> Result<Vec<EngineKind>, EngineError> {
    if s.eq_ignore_ascii_case("both") || s.eq_ignore_ascii_case("all") {
        return Ok(EngineKind::ALL.to_vec());
    }
    s.split(',').map(|p| p.trim().parse()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_are_refused() {
        for kind in EngineKind::ALL {
            assert_eq!(kind.name().parse::<EngineKind>().unwrap(), kind);
        }
        assert_eq!(parse_engines("both").unwrap(), EngineKind::ALL.to_vec());
        assert_eq!(
            parse_engines("mujoco,rapier").unwrap(),
            vec![EngineKind::Mujoco, EngineKind::Rapier]
        );
        let err = parse_engines("bullet").unwrap_err().to_string();
        assert!(err.contains("bullet"), "{err}");
    }

    #[test]
    fn mujoco_builds_only_with_its_feature() {
        assert_eq!(EngineKind::Mujoco.is_built(), cfg!(feature = "mujoco"));
        if !cfg!(feature = "mujoco") {
            let model = Model::load_g1().expect("G1 model (run deploy/setup.sh)");
            let spec = EngineSpec::new(EngineKind::Mujoco, SimConfig::default());
            let err = spec.build(&model).err().expect("no MuJoCo in this build");
            assert!(err.to_string().contains("--features mujoco"), "{err}");
        }
    }

    #[test]
    fn rapier_builds_the_requested_batch() {
        let model = Model::load_g1().expect("G1 model (run deploy/setup.sh)");
        let sim = SimConfig {
            num_envs: 3,
            ..SimConfig::default()
        };
        let engine = EngineSpec::new(EngineKind::Rapier, sim)
            .build(&model)
            .unwrap();
        assert_eq!(engine.name(), "rapier");
        assert_eq!(engine.num_envs(), 3);
    }
}
