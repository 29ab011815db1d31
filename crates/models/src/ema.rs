//! Exponential moving average of a module's weights (diffusion_policy's `EMAModel`): decay
//! `1 - (1 + step / inv_gamma)^(-power)` clamped to `[min_decay, max_decay]`, zero on the
//! first update. Burn has no EMA helper: a [`ModuleVisitor`] reads the weights and a
//! [`ModuleMapper`] writes the averages into a copy.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::error::ModelError;

/// EMA hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmaConfig {
    /// Whether the DDPM student keeps and ships an EMA of its weights.
    pub enabled: bool,
    /// Warm-up power (0.75 in diffusion_policy).
    pub power: f64,
    /// Warm-up inverse gamma.
    pub inv_gamma: f64,
    /// Lower bound of the decay.
    pub min_decay: f64,
    /// Upper bound of the decay.
    pub max_decay: f64,
}

impl Default for EmaConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            power: 0.75,
            inv_gamma: 1.0,
            min_decay: 0.0,
            max_decay: 0.9999,
        }
    }
}

impl EmaConfig {
    /// Decay used by the update after optimisation step `optimization_step` (0-based count
    /// of updates already made).
    pub fn decay(&self, optimization_step: u64) -> f64 {
        let step = optimization_step.saturating_sub(1);
        if step == 0 {
            return 0.0;
        }
        let value = 1.0 - (1.0 + step as f64 / self.inv_gamma).powf(-self.power);
        value.clamp(self.min_decay, self.max_decay)
    }
}

struct Reader {
    values: Vec<Vec<f32>>,
    error: Option<String>,
}

impl ModuleVisitor for Reader {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        match param.val().try_into_vec_as::<f32>() {
            Ok(v) => self.values.push(v),
            Err(e) => {
                self.error.get_or_insert(format!("{e:?}"));
                self.values.push(Vec::new());
            }
        }
    }
}

/// Reads every float parameter of `module`, in visiting order.
pub fn read_parameters<M: Module>(module: &M) -> Result<Vec<Vec<f32>>, ModelError> {
    let mut reader = Reader {
        values: Vec::new(),
        error: None,
    };
    module.visit(&mut reader);
    match reader.error {
        Some(reason) => Err(ModelError::TensorRead {
            stage: "reading parameters".into(),
            reason,
        }),
        None => Ok(reader.values),
    }
}

struct Writer<'a> {
    values: &'a [Vec<f32>],
    index: usize,
    device: Device,
    error: Option<String>,
}

impl ModuleMapper for Writer<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let i = self.index;
        self.index += 1;
        let Some(values) = self.values.get(i) else {
            self.error
                .get_or_insert(format!("no value for parameter {i}"));
            return param;
        };
        let device = self.device.clone();
        let mut bad = None;
        let mapped = param.map(|t| {
            let shape = t.shape();
            if shape.num_elements() != values.len() {
                bad = Some(format!(
                    "parameter {i}: {} values for shape {:?}",
                    values.len(),
                    shape
                ));
                return t;
            }
            Tensor::from_data(TensorData::new(values.clone(), shape), &device)
        });
        if let Some(b) = bad {
            self.error.get_or_insert(b);
        }
        mapped
    }
}

/// Writes `values` (as from [`read_parameters`]) into `module`'s float parameters on `device`.
pub fn write_parameters<M: Module>(
    module: M,
    values: &[Vec<f32>],
    device: &Device,
) -> Result<M, ModelError> {
    let mut writer = Writer {
        values,
        index: 0,
        device: device.clone(),
        error: None,
    };
    let out = module.map(&mut writer);
    if writer.index != values.len() && writer.error.is_none() {
        writer.error = Some(format!(
            "module has {} parameters, {} values given",
            writer.index,
            values.len()
        ));
    }
    match writer.error {
        Some(reason) => Err(ModelError::input("parameter values", reason)),
        None => Ok(out),
    }
}

/// The running average.
#[derive(Debug, Clone)]
pub struct Ema {
    config: EmaConfig,
    values: Vec<Vec<f32>>,
    updates: u64,
}

impl Ema {
    /// Starts from the module's current weights.
    pub fn new<M: Module>(config: EmaConfig, module: &M) -> Result<Self, ModelError> {
        Ok(Self {
            config,
            values: read_parameters(module)?,
            updates: 0,
        })
    }

    /// Restores a saved average (`updates` = number of updates already made).
    pub fn from_parts(config: EmaConfig, values: Vec<Vec<f32>>, updates: u64) -> Self {
        Self {
            config,
            values,
            updates,
        }
    }

    /// Number of updates made.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Folds the module's current weights into the average.
    pub fn update<M: Module>(&mut self, module: &M) -> Result<(), ModelError> {
        let decay = self.config.decay(self.updates) as f32;
        let current = read_parameters(module)?;
        if current.len() != self.values.len() {
            return Err(ModelError::input("ema update", "parameter count changed"));
        }
        for (avg, cur) in self.values.iter_mut().zip(current) {
            for (a, c) in avg.iter_mut().zip(cur) {
                *a = decay * *a + (1.0 - decay) * c;
            }
        }
        self.updates += 1;
        Ok(())
    }

    /// A copy of `module` holding the averaged weights, on `device`.
    pub fn apply<M: Module>(&self, module: M, device: &Device) -> Result<M, ModelError> {
        write_parameters(module, &self.values, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mlp::MlpConfig;

    #[test]
    fn decay_warm_up_and_average() {
        let c = EmaConfig::default();
        assert_eq!(c.decay(0), 0.0);
        assert_eq!(c.decay(1), 0.0);
        assert!((c.decay(2) - (1.0 - 2f64.powf(-0.75))).abs() < 1e-12);
        assert!(c.decay(10_000_000) <= 0.9999);

        let device = crate::default_device();
        let cfg = MlpConfig::new().with_hidden_sizes(vec![4]).with_heads(1);
        let a = crate::locked_init(&device, |d| cfg.init(d));
        let b = crate::locked_init(&device, |d| cfg.init(d));
        let mut ema = Ema::new(c.clone(), &a).unwrap();
        ema.update(&b).unwrap(); // decay 0: copy of b
        let vb = read_parameters(&b).unwrap();
        let avg = read_parameters(&ema.apply(a.clone(), &device).unwrap()).unwrap();
        assert_eq!(avg, vb);
        ema.update(&a).unwrap(); // decay 0 again (step 1)
        ema.update(&b).unwrap(); // decay d2
        let d = c.decay(2) as f32;
        let va = read_parameters(&a).unwrap();
        let avg = read_parameters(&ema.apply(a, &device).unwrap()).unwrap();
        let want = d * va[0][0] + (1.0 - d) * vb[0][0];
        assert!((avg[0][0] - want).abs() < 1e-6);
    }
}
