//! Parameters: deterministic initialisation, target-network blending and
//! flat access.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Tensor, TensorData};
use rand::Rng;
use rand::RngExt as _;

/// Re-initialises every float parameter from `rng`, as PyTorch's defaults
/// do for linear and convolution layers: weights and biases uniform in
/// `+-1/sqrt(fan_in)`; LayerNorm scales 1 and shifts 0. burn's own
/// initialisers draw from a device-global generator; this makes a network
/// a function of the caller's seed alone.
pub fn init_params<M: Module>(module: M, rng: &mut impl Rng) -> M {
    let mut mapper = Init {
        rng,
        path: Vec::new(),
        fan_in: 1,
    };
    module.map(&mut mapper)
}

struct Init<'a, R> {
    rng: &'a mut R,
    path: Vec<String>,
    /// Fan-in of the last weight seen (a bias follows its weight).
    fan_in: usize,
}

impl<R: Rng> ModuleMapper for Init<'_, R> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let name = self.path.last().map(String::as_str).unwrap_or_default();
        param.map(|t| {
            let shape = t.shape();
            let dims = shape.dims::<D>();
            let n: usize = dims.iter().product();
            let values: Vec<f32> = match name {
                "gamma" => vec![1.0; n],
                "beta" => vec![0.0; n],
                _ => {
                    if name == "weight" {
                        // burn: linear [in, out], convolution [out, in, kh, kw].
                        self.fan_in = match D {
                            2 => dims[0],
                            _ => dims[1..].iter().product(),
                        };
                    }
                    let bound = 1.0 / (self.fan_in.max(1) as f32).sqrt();
                    (0..n)
                        .map(|_| self.rng.random_range(-bound..=bound))
                        .collect()
                }
            };
            let device = t.device();
            let require_grad = t.is_require_grad();
            Tensor::<D>::from_data(TensorData::new(values, dims), &device)
                .set_require_grad(require_grad)
        })
    }
}

/// Every float parameter of `module`, flattened, in visiting order (for
/// checks and tests; copies the values to the host).
pub fn flat_params<M: Module>(module: &M) -> Vec<Vec<f32>> {
    struct Collect(Vec<Vec<f32>>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let values = param
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap_or_default();
            self.0.push(values);
        }
    }
    let mut c = Collect(Vec::new());
    module.visit(&mut c);
    c.0
}

/// `target <- (1 - tau) target + tau online`, parameter by parameter (the
/// two modules must have the same architecture; the result is detached).
pub fn polyak<M: Module>(target: M, online: &M, tau: f32) -> M {
    struct Online(Vec<Tensor<1>>);
    impl ModuleVisitor for Online {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let t = param.val().detach();
            let n = t.shape().num_elements();
            self.0.push(t.reshape([n]));
        }
    }
    struct Blend {
        online: std::vec::IntoIter<Tensor<1>>,
        tau: f32,
    }
    impl ModuleMapper for Blend {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let Some(o) = self.online.next() else {
                return param;
            };
            let tau = self.tau;
            param.map(|t| {
                let dims = t.shape().dims::<D>();
                let require_grad = t.is_require_grad();
                let o: Tensor<D> = o.reshape(dims);
                (t.detach() * (1.0 - tau) + o * tau)
                    .detach()
                    .set_require_grad(require_grad)
            })
        }
    }
    let mut collect = Online(Vec::new());
    online.visit(&mut collect);
    target.map(&mut Blend {
        online: collect.0.into_iter(),
        tau,
    })
}
