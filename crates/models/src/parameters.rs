//! Reading and writing every float parameter of a Burn module as plain vectors, in visiting
//! order: a [`ModuleVisitor`] reads, a [`ModuleMapper`] writes into a copy. Training's EMA
//! averages through these, and tests use them to plant weights (NaN, say) in a network.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor, TensorData};

use crate::error::ModelError;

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
