//! Resume states on disk and the parts of them this crate owns: a
//! [`mm_core::State`] as one safetensors file (written atomically), burn
//! modules' parameters, burn optimisers' moments and the CPU path's Adam.
//!
//! burn keys an optimiser's moments by the random [`ParamId`] of each
//! parameter, drawn when the module is made. A resumed process makes its
//! modules afresh, with new ids, so [`Optimizer::save_state`] stores the
//! ids beside the moments (in the module's visiting order) and
//! [`Optimizer::load_state`] gives the fresh module the saved ids before
//! loading them: the next step then uses exactly the moments it would have.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::OptimizerRecord;
use burn::tensor::{Bytes, Tensor};
use mm_core::state::{Array, State, check_len, key};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::checkpoint::Checkpoint;
use crate::cpu::Adam;
use crate::optim::Optimizer;

fn state_error(key: &str, why: impl Into<String>) -> mm_core::Error {
    mm_core::Error::State {
        key: key.to_owned(),
        why: why.into(),
    }
}

fn file_error(path: &Path, why: impl std::fmt::Display) -> mm_core::Error {
    mm_core::Error::other(crate::Error::Checkpoint {
        path: path.display().to_string(),
        why: why.to_string(),
    })
}

/// Writes `state` and `metadata` to `path` as one safetensors file,
/// atomically (a temporary file in the same folder, then a rename): a
/// crash leaves the previous file whole.
pub fn write(
    path: &Path,
    state: &State,
    metadata: &BTreeMap<String, String>,
) -> mm_core::Result<()> {
    let bytes: Vec<(&str, Dtype, Vec<u8>, usize)> = state
        .iter()
        .map(|(k, a)| {
            let (dtype, b) = match a {
                Array::F32(v) => (Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
                Array::F64(v) => (Dtype::F64, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
                Array::U64(v) => (Dtype::U64, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
                Array::U8(v) => (Dtype::U8, v.clone()),
            };
            (k, dtype, b, a.len())
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(k, dtype, b, n)| TensorView::new(*dtype, vec![*n], b).map(|v| (*k, v)))
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| file_error(path, format!("cannot build tensor views: {e}")))?;
    let meta: HashMap<String, String> = metadata.clone().into_iter().collect();
    let buffer = safetensors::serialize(views, Some(meta))
        .map_err(|e| file_error(path, format!("cannot serialize: {e}")))?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| file_error(dir, e))?;
    }
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, buffer).map_err(|e| file_error(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| file_error(path, e))
}

/// Reads a file [`write`] wrote: the state and the metadata. A file that
/// is not one (truncated, another format) is an error naming it.
pub fn read(path: &Path) -> mm_core::Result<(State, BTreeMap<String, String>)> {
    let bytes = std::fs::read(path).map_err(|e| file_error(path, e))?;
    let (_, header) = SafeTensors::read_metadata(&bytes)
        .map_err(|e| file_error(path, format!("not a safetensors file: {e}")))?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| file_error(path, format!("not a safetensors file: {e}")))?;
    let mut state = State::new();
    for (name, view) in st.tensors() {
        let data = view.data();
        let array = match view.dtype() {
            Dtype::F32 => Array::F32(
                data.chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
            ),
            Dtype::F64 => Array::F64(
                data.chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                    .collect(),
            ),
            Dtype::U64 => Array::U64(
                data.chunks_exact(8)
                    .map(|c| u64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                    .collect(),
            ),
            Dtype::U8 => Array::U8(data.to_vec()),
            other => {
                return Err(file_error(path, format!("tensor {name} is {other:?}")));
            }
        };
        state.put(name, array);
    }
    let metadata = header
        .metadata()
        .clone()
        .map(|m| m.into_iter().collect())
        .unwrap_or_default();
    Ok((state, metadata))
}

/// Stores every float parameter of `module` under `prefix` (as
/// [`Checkpoint::add_module`] names them), with its shape.
pub fn put_module<M: Module>(state: &mut State, prefix: &str, module: &M) {
    let mut ck = Checkpoint::new();
    ck.add_module(prefix, module);
    for (name, (shape, values)) in ck.tensors {
        state.put(
            format!("{name}.shape"),
            Array::U64(shape.iter().map(|&d| d as u64).collect()),
        );
        state.put(name, Array::F32(values));
    }
}

/// `module` with the parameters [`put_module`] stored under `prefix`;
/// refused, naming the key, when a name or shape differs.
pub fn load_module<M: Module>(state: &State, prefix: &str, module: M) -> mm_core::Result<M> {
    let mut ck = Checkpoint::new();
    ck.add_module(prefix, &module);
    let names: Vec<String> = ck.tensors.keys().cloned().collect();
    let mut from_state = Checkpoint::new();
    for name in names {
        let shape_key = format!("{name}.shape");
        let shape: Vec<usize> = state
            .u64s(&shape_key)?
            .iter()
            .map(|&d| usize::try_from(d).map_err(|_| state_error(&shape_key, "too large")))
            .collect::<mm_core::Result<_>>()?;
        let values = state.f32s_len(&name, shape.iter().product())?.to_vec();
        from_state.tensors.insert(name, (shape, values));
    }
    from_state
        .load_module(prefix, module, Path::new("<resume state>"))
        .map_err(|e| state_error(prefix, e.to_string()))
}

/// The ids of a module's float parameters, in visiting order.
fn param_ids<M: Module>(module: &M) -> Vec<u64> {
    struct Ids(Vec<u64>);
    impl ModuleVisitor for Ids {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.push(param.id.val());
        }
    }
    let mut ids = Ids(Vec::new());
    module.visit(&mut ids);
    ids.0
}

/// `module` with its float parameters' ids replaced, in visiting order.
fn with_param_ids<M: Module>(module: M, ids: &[u64]) -> M {
    struct SetIds<'a>(std::slice::Iter<'a, u64>);
    impl ModuleMapper for SetIds<'_> {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let (id, value, mapper) = param.consume();
            let id = self.0.next().map_or(id, |&v| ParamId::from(v));
            Param::from_mapped_value(id, value, mapper)
        }
    }
    module.map(&mut SetIds(ids.iter()))
}

impl Optimizer {
    /// Writes the optimiser's moments for `module` (the module it steps)
    /// and its step count under `prefix`.
    pub fn save_state<M: Module>(
        &self,
        prefix: &str,
        module: &M,
        state: &mut State,
    ) -> mm_core::Result<()> {
        let record = self
            .inner
            .to_record()
            .into_bytes()
            .map_err(|e| state_error(prefix, format!("cannot encode the optimiser: {e}")))?;
        state.put(key(prefix, "record"), Array::U8(record.to_vec()));
        state.put(key(prefix, "param_ids"), Array::U64(param_ids(module)));
        state.put_u64(key(prefix, "steps"), self.steps);
        Ok(())
    }

    /// Restores what [`Optimizer::save_state`] wrote under `prefix`, and
    /// returns `module` (a freshly made module of the same architecture,
    /// its parameters already restored) with the saved parameter ids that
    /// key the moments.
    pub fn load_state<M: Module>(
        &mut self,
        prefix: &str,
        module: M,
        state: &State,
    ) -> mm_core::Result<M> {
        let ids_key = key(prefix, "param_ids");
        let ids = state.u64s(&ids_key)?;
        check_len(&ids_key, ids.len(), param_ids(&module).len())?;
        let module = with_param_ids(module, ids);
        let record_key = key(prefix, "record");
        let record =
            OptimizerRecord::from_bytes(Bytes::from_bytes_vec(state.bytes(&record_key)?.to_vec()))
                .map_err(|e| state_error(&record_key, format!("not an optimiser record: {e}")))?;
        self.inner = self.inner.clone().load_record(record);
        self.steps = state.u64(&key(prefix, "steps"))?;
        Ok(module)
    }
}

impl Adam {
    /// Writes the moments and the step count under `prefix`.
    pub fn save_state(&self, prefix: &str, state: &mut State) {
        state.put(key(prefix, "m"), Array::F32(self.m.clone()));
        state.put(key(prefix, "v"), Array::F32(self.v.clone()));
        state.put_u64(key(prefix, "steps"), self.steps);
    }

    /// Restores what [`Adam::save_state`] wrote under `prefix` (the same
    /// number of parameters).
    pub fn load_state(&mut self, prefix: &str, state: &State) -> mm_core::Result<()> {
        state.copy_f32s(&key(prefix, "m"), &mut self.m)?;
        state.copy_f32s(&key(prefix, "v"), &mut self.v)?;
        self.steps = state.u64(&key(prefix, "steps"))?;
        Ok(())
    }
}

#[cfg(test)]
#[expect(clippy::unwrap_used, reason = "tests")]
mod tests {
    use burn::tensor::{Device, TensorData};
    use rand::SeedableRng as _;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::{LrSchedule, Mlp, MlpConfig, OptimizerConfig, flat_params, init_params};

    fn mlp(seed: u64, device: &Device) -> Mlp {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        init_params(MlpConfig::new(3, &[8], 2).init(device), &mut rng)
    }

    fn step(opt: &mut Optimizer, net: Mlp, device: &Device) -> Mlp {
        let x = Tensor::<2>::from_data(
            TensorData::new(vec![0.5f32, -1.0, 2.0, 0.1, 0.2, 0.3], [2, 3]),
            device,
        );
        let loss = net.forward(x).powi_scalar(2).mean();
        opt.minimise("test", loss, net).expect("finite")
    }

    /// Two steps, or one step, a save, a fresh process's modules and
    /// optimiser, a load and the second step: the same parameters.
    #[test]
    fn a_restored_optimiser_takes_the_same_step() {
        let device = crate::train_device();
        let config = OptimizerConfig::adam(LrSchedule::constant(1e-2));
        let mut opt = Optimizer::new(config).expect("an optimiser");
        let net = step(&mut opt, mlp(1, &device), &device);
        let mut state = State::new();
        put_module(&mut state, "net", &net);
        opt.save_state("opt", &net, &mut state).expect("saved");
        let direct = step(&mut opt, net, &device);

        let fresh = load_module(&state, "net", mlp(99, &device)).expect("loaded");
        let mut opt2 = Optimizer::new(config).expect("an optimiser");
        let fresh = opt2.load_state("opt", fresh, &state).expect("loaded");
        assert_eq!(opt2.steps(), 1);
        let resumed = step(&mut opt2, fresh, &device);
        assert_eq!(flat_params(&direct), flat_params(&resumed));
    }

    #[test]
    fn a_state_file_round_trips_and_a_truncated_one_is_refused() {
        let dir = tempfile::tempdir().expect("a temp dir");
        let path = dir.path().join("resume.safetensors");
        let mut state = State::new();
        state.put("a", Array::F32(vec![1.5, -2.0]));
        state.put("b", Array::F64(vec![0.1]));
        state.put("c", Array::U64(vec![u64::MAX, 3]));
        state.put("d", Array::U8(vec![]));
        let meta = BTreeMap::from([("kind".to_owned(), "test".to_owned())]);
        write(&path, &state, &meta).expect("written");
        let (back, back_meta) = read(&path).expect("read");
        assert_eq!(back, state);
        assert_eq!(back_meta, meta);
        let bytes = std::fs::read(&path).expect("bytes");
        std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("truncated");
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("resume.safetensors"), "{e}");
    }
}
