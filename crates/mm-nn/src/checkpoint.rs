//! Checkpoints as safetensors files: the float parameters of one or more
//! modules under prefixed names (`actor.encoder.convs.0.weight`), and string
//! metadata (the resolved config, the step, what the file holds).
//!
//! Writing is atomic (a temporary file in the same folder, then a rename),
//! so a crash never leaves a half-written checkpoint under the real name.
//! Loading refuses, with an error naming the tensor, any file whose
//! parameter names or shapes differ from the module's.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Tensor, TensorData};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::{Error, Result};

/// Named tensors and metadata, to be written or just read.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Checkpoint {
    /// `name -> (shape, values)`.
    pub tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    /// String metadata.
    pub metadata: BTreeMap<String, String>,
}

/// Parameter names of a module: the path of field names and indices.
struct Named<'p, F> {
    path: Vec<String>,
    prefix: &'p str,
    f: F,
}

impl<F> Named<'_, F> {
    fn name(&self) -> String {
        let mut s = self.prefix.to_owned();
        for p in &self.path {
            s.push('.');
            s.push_str(p);
        }
        s
    }
}

impl<F: FnMut(String, Vec<usize>, Option<Tensor<1>>)> ModuleVisitor for Named<'_, F> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        let shape = t.shape().dims::<D>().to_vec();
        let n: usize = shape.iter().product();
        let name = self.name();
        // An empty tensor (a layer with no outputs, as the map decoder of
        // a model without a map) has no values; burn reads a 0 in a
        // reshape as "keep this dimension", so it is not reshaped.
        let values = (n > 0).then(|| t.reshape([n]));
        (self.f)(name, shape, values);
    }
}

/// The values of a tensor on the host.
pub(crate) fn host_values(t: Tensor<1>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}

impl Checkpoint {
    /// An empty checkpoint.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds every float parameter of `module` under `prefix`.
    pub fn add_module<M: Module>(&mut self, prefix: &str, module: &M) {
        let tensors = &mut self.tensors;
        let mut v = Named {
            path: Vec::new(),
            prefix,
            f: |name: String, shape: Vec<usize>, t: Option<Tensor<1>>| {
                let values = t.map(host_values).unwrap_or_default();
                tensors.insert(name, (shape, values));
            },
        };
        module.visit(&mut v);
    }

    /// Adds a metadata entry.
    pub fn set_meta(&mut self, key: &str, value: impl Into<String>) {
        self.metadata.insert(key.to_owned(), value.into());
    }

    /// A metadata entry, or an error naming the missing key.
    pub fn meta(&self, key: &str, path: &Path) -> Result<&str> {
        self.metadata
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| Error::Checkpoint {
                path: path.display().to_string(),
                why: format!("no metadata entry {key:?}"),
            })
    }

    /// Writes the file atomically (temporary file, then rename).
    pub fn write(&self, path: &Path) -> Result<()> {
        let io = |source| Error::Io {
            path: path.display().to_string(),
            source,
        };
        let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = self
            .tensors
            .iter()
            .map(|(k, (shape, v))| {
                let b: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
                (k.clone(), b, shape.clone())
            })
            .collect();
        let views = bytes
            .iter()
            .map(|(k, b, shape)| {
                TensorView::new(Dtype::F32, shape.clone(), b).map(|v| (k.clone(), v))
            })
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| self.error(path, format!("cannot build tensor views: {e}")))?;
        let meta: HashMap<String, String> = self.metadata.clone().into_iter().collect();
        let buffer = safetensors::serialize(views, Some(meta))
            .map_err(|e| self.error(path, format!("cannot serialize: {e}")))?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let tmp = path.with_extension("safetensors.partial");
        std::fs::write(&tmp, buffer).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads a file written by [`Checkpoint::write`] (any safetensors file of
    /// f32 tensors).
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.display().to_string(),
            source,
        })?;
        let bad = |why: String| Error::Checkpoint {
            path: path.display().to_string(),
            why,
        };
        let (_, header) = SafeTensors::read_metadata(&bytes)
            .map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let st = SafeTensors::deserialize(&bytes)
            .map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let mut out = Self::new();
        if let Some(m) = header.metadata() {
            out.metadata.extend(m.clone());
        }
        for (name, view) in st.tensors() {
            if view.dtype() != Dtype::F32 {
                return Err(bad(format!(
                    "tensor {name} is {:?}, expected F32",
                    view.dtype()
                )));
            }
            let values = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            out.tensors.insert(name, (view.shape().to_vec(), values));
        }
        Ok(out)
    }

    /// Reads `path` and checks that it was written by the same kind of
    /// model with the same config: the metadata `kind` must equal `kind`
    /// (`what` names it in the error, e.g. "a SAC checkpoint") and `config`
    /// must equal `config` (the JSON the writer stored).
    pub fn read_expecting(path: &Path, kind: &str, what: &str, config: &str) -> Result<Self> {
        let ck = Self::read_of_kind(path, kind, what)?;
        let theirs = ck.meta("config", path)?;
        if theirs != config {
            return Err(ck.error(
                path,
                format!("saved with another config: {theirs} (this one: {config})"),
            ));
        }
        Ok(ck)
    }

    /// Reads `path` and checks its metadata `kind` (`what` names it in the
    /// error).
    pub fn read_of_kind(path: &Path, kind: &str, what: &str) -> Result<Self> {
        let ck = Self::read(path)?;
        if ck.meta("kind", path)? != kind {
            return Err(ck.error(path, format!("not {what}")));
        }
        Ok(ck)
    }

    /// As [`Checkpoint::read_expecting`], comparing configs as values: the
    /// stored JSON is parsed into `C` (fields added since it was written
    /// take their serde defaults) and must equal `config`. A checkpoint
    /// written before a new setting existed loads when that setting has its
    /// default; any other difference is refused as before.
    pub fn read_expecting_config<C>(path: &Path, kind: &str, what: &str, config: &C) -> Result<Self>
    where
        C: serde::Serialize + serde::de::DeserializeOwned + PartialEq,
    {
        let ck = Self::read_of_kind(path, kind, what)?;
        let theirs = ck.meta("config", path)?;
        if matches!(serde_json::from_str::<C>(theirs), Ok(c) if c == *config) {
            return Ok(ck);
        }
        let ours = serde_json::to_string(config)
            .map_err(|e| ck.error(path, format!("cannot describe this config: {e}")))?;
        Err(ck.error(
            path,
            format!("saved with another config: {theirs} (this one: {ours})"),
        ))
    }

    /// `module` with every float parameter replaced by the tensor of the same
    /// name under `prefix`. Refused, naming the tensor: a name missing from
    /// the file, a shape that differs, a tensor under `prefix` the module
    /// does not have, a non-finite value.
    pub fn load_module<M: Module>(&self, prefix: &str, module: M, path: &Path) -> Result<M> {
        // First the names and shapes the module expects.
        let mut expected = Vec::new();
        let mut v = Named {
            path: Vec::new(),
            prefix,
            f: |name: String, shape: Vec<usize>, _t: Option<Tensor<1>>| {
                expected.push((name, shape));
            },
        };
        module.visit(&mut v);
        let bad = |why: String| Error::Checkpoint {
            path: path.display().to_string(),
            why,
        };
        for (name, shape) in &expected {
            match self.tensors.get(name) {
                None => return Err(bad(format!("no tensor {name} (another architecture?)"))),
                Some((s, _)) if s != shape => {
                    return Err(bad(format!(
                        "tensor {name} has shape {s:?}, the network {shape:?} (another architecture or config?)"
                    )));
                }
                Some((_, v)) if v.iter().any(|x| !x.is_finite()) => {
                    return Err(bad(format!("tensor {name} holds a NaN or infinite value")));
                }
                Some(_) => {}
            }
        }
        let dotted = format!("{prefix}.");
        let known: std::collections::BTreeSet<&str> =
            expected.iter().map(|(n, _)| n.as_str()).collect();
        if let Some(extra) = self
            .tensors
            .keys()
            .find(|k| k.starts_with(&dotted) && !known.contains(k.as_str()))
        {
            return Err(bad(format!(
                "tensor {extra} is not a parameter of the network (another architecture?)"
            )));
        }
        struct Load<'a> {
            path: Vec<String>,
            prefix: &'a str,
            tensors: &'a BTreeMap<String, (Vec<usize>, Vec<f32>)>,
        }
        impl ModuleMapper for Load<'_> {
            fn enter_module(&mut self, name: &str, _container_type: &str) {
                self.path.push(name.to_owned());
            }
            fn exit_module(&mut self, _name: &str, _container_type: &str) {
                self.path.pop();
            }
            fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
                let mut name = self.prefix.to_owned();
                for p in &self.path {
                    name.push('.');
                    name.push_str(p);
                }
                let Some((shape, values)) = self.tensors.get(&name) else {
                    return param; // checked above: cannot happen
                };
                if values.is_empty() {
                    return param; // an empty tensor: nothing to load
                }
                param.map(|t| {
                    let require_grad = t.is_require_grad();
                    Tensor::<D>::from_data(
                        TensorData::new(values.clone(), shape.clone()),
                        &t.device(),
                    )
                    .set_require_grad(require_grad)
                })
            }
        }
        Ok(module.map(&mut Load {
            path: Vec::new(),
            prefix,
            tensors: &self.tensors,
        }))
    }

    /// The values of the flat tensor `name`, read from `path`, which must
    /// hold `len` finite values (`what` names the model in the error: "this
    /// model has 12"). Refused, naming the tensor: missing, another
    /// length, a non-finite value.
    pub fn flat_tensor(&self, name: &str, len: usize, what: &str, path: &Path) -> Result<Vec<f32>> {
        let Some((_, values)) = self.tensors.get(name) else {
            return Err(self.error(path, format!("no tensor {name}")));
        };
        if values.len() != len {
            return Err(self.error(
                path,
                format!(
                    "tensor {name} has {} values, this {what} {len}",
                    values.len()
                ),
            ));
        }
        if values.iter().any(|v| !v.is_finite()) {
            return Err(self.error(path, format!("tensor {name} holds non-finite values")));
        }
        Ok(values.clone())
    }

    fn error(&self, path: &Path, why: String) -> Error {
        Error::Checkpoint {
            path: path.display().to_string(),
            why,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    struct Settings {
        width: u32,
        #[serde(default)]
        added_later: bool,
    }

    /// A layer with no outputs (the map decoder of a model without a map)
    /// is written and read back without values, and the layers around it
    /// keep theirs.
    #[test]
    fn an_empty_tensor_round_trips() {
        let device = crate::device();
        let net = crate::MlpConfig::new(3, &[4], 0).init(&device);
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("empty.safetensors");
        let mut ck = Checkpoint::new();
        ck.add_module("net", &net);
        assert!(ck.tensors.values().any(|(_, v)| v.is_empty()));
        ck.write(&path).expect("write");
        let read = Checkpoint::read(&path).expect("read");
        let fresh = crate::MlpConfig::new(3, &[4], 0).init(&device);
        let loaded = read.load_module("net", fresh, &path).expect("load");
        let mut again = Checkpoint::new();
        again.add_module("net", &loaded);
        assert_eq!(again.tensors, ck.tensors);
    }

    #[test]
    fn a_flat_tensor_is_read_only_when_present_of_its_length_and_finite() {
        let mut ck = Checkpoint::new();
        ck.tensors
            .insert("w".to_owned(), (vec![3], vec![1.0, 2.0, 3.0]));
        ck.tensors
            .insert("bad".to_owned(), (vec![2], vec![1.0, f32::NAN]));
        let path = Path::new("model.safetensors");
        assert_eq!(
            ck.flat_tensor("w", 3, "model", path).expect("w"),
            [1.0, 2.0, 3.0]
        );
        for (name, len, says) in [
            ("none", 3, "no tensor none"),
            ("w", 4, "tensor w has 3 values, this model 4"),
            ("bad", 2, "tensor bad holds non-finite values"),
        ] {
            let e = ck
                .flat_tensor(name, len, "model", path)
                .expect_err(name)
                .to_string();
            assert!(e.contains(says) && e.contains("model.safetensors"), "{e}");
        }
    }

    #[test]
    fn a_checkpoint_from_before_a_new_setting_loads_when_it_has_its_default() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("old.safetensors");
        let mut ck = Checkpoint::new();
        ck.set_meta("kind", "test");
        // Written before `added_later` existed.
        ck.set_meta("config", r#"{"width":4}"#);
        ck.write(&path).expect("write");
        let now = Settings {
            width: 4,
            added_later: false,
        };
        Checkpoint::read_expecting_config(&path, "test", "a test checkpoint", &now)
            .expect("the default value of a new setting matches");
        for other in [
            Settings {
                width: 4,
                added_later: true,
            },
            Settings {
                width: 5,
                added_later: false,
            },
        ] {
            let err = Checkpoint::read_expecting_config(&path, "test", "a test", &other)
                .expect_err("another config is refused")
                .to_string();
            assert!(err.contains("saved with another config"), "{err}");
        }
        let err = Checkpoint::read_expecting_config(&path, "other", "another kind", &now)
            .expect_err("another kind is refused")
            .to_string();
        assert!(err.contains("not another kind"), "{err}");
    }
}
