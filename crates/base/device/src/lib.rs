//! Where networks run, one answer for every network of the project (the tracker's, the
//! generator's, the evaluator's): candle's device, the path a network's updates take on it
//! ([`Backend`]), and the rate the device's matrix product sustains, the ceiling of any update on
//! it.

use candle_core::{DType, Device, Tensor};

/// The device networks run on: CUDA 0 when built with the `cuda` feature and one is present,
/// else the CPU.
pub fn candle_device() -> Device {
    #[cfg(feature = "cuda")]
    if let Ok(d) = Device::new_cuda(0) {
        return d;
    }
    Device::Cpu
}

/// What a device is, as reports name it: `cuda`, `metal` or `cpu`.
pub fn device_name(device: &Device) -> &'static str {
    if device.is_cuda() {
        "cuda"
    } else if device.is_metal() {
        "metal"
    } else {
        "cpu"
    }
}

/// What this device's matrix product sustains (GFLOP/s) on `(rows x inner) x (inner x cols)`,
/// the shape of a minibatch through one layer, timed over about `seconds`: the ceiling any
/// network update on it can reach.
pub fn matmul_gflops(
    device: &Device,
    rows: usize,
    inner: usize,
    cols: usize,
    seconds: f64,
) -> candle_core::Result<f64> {
    let a = Tensor::ones((rows, inner), DType::F32, device)?;
    // Transposed, as a linear layer multiplies by its weight.
    let w = Tensor::ones((cols, inner), DType::F32, device)?;
    let run = || -> candle_core::Result<()> {
        a.matmul(&w.t()?)?.sum_all()?.to_scalar::<f32>()?;
        Ok(())
    };
    run()?;
    let clock = std::time::Instant::now();
    let mut n = 0usize;
    while n < 3 || clock.elapsed().as_secs_f64() < seconds {
        run()?;
        n += 1;
    }
    let flop = 2.0 * (rows * inner * cols) as f64 * n as f64;
    Ok(flop / clock.elapsed().as_secs_f64() / 1e9)
}

/// Where a network's updates (and the tracker's rollout inference) run: on hand-written CPU
/// passes over faer's GEMM, or on candle's tensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// The networks on faer's GEMM with hand-written gradients (`gentrack-ppo`'s and
    /// `gentrack-flow`'s `cpu` modules): a network on the CPU.
    Cpu,
    /// candle's tensors and autograd: a network on CUDA, and the reference the CPU path is held
    /// to.
    Candle,
}

impl std::str::FromStr for Backend {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Backend, String> {
        [Backend::Cpu, Backend::Candle]
            .into_iter()
            .find(|b| b.name() == s)
            .ok_or_else(|| format!("`{s}`: cpu or candle"))
    }
}

impl Backend {
    /// The name configs and flags give it (its serde name).
    pub fn name(self) -> &'static str {
        match self {
            Backend::Cpu => "cpu",
            Backend::Candle => "candle",
        }
    }

    /// The path for a network on `device`.
    pub fn for_device(device: &Device) -> Backend {
        if device.is_cpu() {
            Backend::Cpu
        } else {
            Backend::Candle
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_are_named_as_configs_give_them_and_a_cpu_takes_the_cpu_path() {
        for b in [Backend::Cpu, Backend::Candle] {
            assert_eq!(b.name().parse::<Backend>(), Ok(b));
        }
        let err = "gpu".parse::<Backend>().unwrap_err();
        assert!(
            err.contains("`gpu`") && err.contains("cpu or candle"),
            "{err}"
        );
        assert_eq!(Backend::for_device(&Device::Cpu), Backend::Cpu);
        assert_eq!(device_name(&Device::Cpu), "cpu");
        let rate = matmul_gflops(&Device::Cpu, 32, 64, 48, 0.01).unwrap();
        assert!(rate.is_finite() && rate > 0.0, "{rate}");
    }
}
