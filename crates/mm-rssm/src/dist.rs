//! Categorical latents: unimix probabilities, straight-through samples and
//! the balanced KL terms with free bits (Dreamer V3).

use burn::tensor::activation::softmax;
use burn::tensor::{Tensor, TensorData};
use rand::{Rng, RngExt as _};

/// Probabilities of `[n, stoch, classes]` logits with `unimix` of the
/// uniform distribution mixed in: `(1 - u) softmax(l) + u / classes`, so no
/// class has probability 0 and every log stays finite.
pub fn unimix_probs(logits: Tensor<3>, unimix: f32) -> Tensor<3> {
    let classes = logits.dims()[2];
    let p = softmax(logits, 2);
    if unimix > 0.0 {
        p * (1.0 - unimix) + unimix / classes as f32
    } else {
        p
    }
}

/// `KL[p || q]` of `[n, stoch, classes]` probabilities, summed over the
/// latents: `[n]`.
pub fn categorical_kl(p: Tensor<3>, q: Tensor<3>) -> Tensor<1> {
    let n = p.dims()[0];
    (p.clone() * (p.log() - q.log()))
        .sum_dim(2)
        .sum_dim(1)
        .reshape([n])
}

/// The dynamics and representation losses of Dreamer V3 (each `[n]`):
/// `max(free, KL[sg(post) || prior])` trains the prior towards the
/// posterior, `max(free, KL[post || sg(prior)])` the posterior towards the
/// prior; below `free` nats a term has no gradient. Third, the KL itself
/// before free bits, detached (for reporting).
pub fn kl_losses(
    post: Tensor<3>,
    prior: Tensor<3>,
    free_bits: f32,
) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
    let kl = categorical_kl(post.clone().detach(), prior.clone());
    let raw = kl.clone().detach();
    let dynamics = kl.clamp_min(free_bits);
    let representation = categorical_kl(post, prior.detach()).clamp_min(free_bits);
    (dynamics, representation, raw)
}

/// One class drawn per latent from `[n, stoch, classes]` probabilities
/// (inverse CDF on the caller's RNG), as one-hot `[n, stoch * classes]`
/// values.
pub fn sample_one_hot(probs: &[f32], classes: usize, rng: &mut impl Rng) -> Vec<f32> {
    let mut out = vec![0.0; probs.len()];
    for (row, o) in probs
        .chunks_exact(classes)
        .zip(out.chunks_exact_mut(classes))
    {
        let u: f32 = rng.random();
        let total: f32 = row.iter().sum();
        let mut mass = u * total;
        let mut pick = classes - 1;
        for (c, &p) in row.iter().enumerate() {
            if mass < p {
                pick = c;
                break;
            }
            mass -= p;
        }
        o[pick] = 1.0;
    }
    out
}

/// A straight-through sample of `[n, stoch, classes]` probabilities:
/// the one-hot draw in the forward pass, the probabilities' gradient in
/// the backward pass (`one_hot + p - sg(p)`), flattened to `[n, stoch *
/// classes]`.
pub fn straight_through(probs: Tensor<3>, rng: &mut impl Rng) -> Tensor<2> {
    let [n, stoch, classes] = probs.dims();
    let values = probs
        .clone()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap_or_default();
    let one_hot = sample_one_hot(&values, classes, rng);
    let device = probs.device();
    let one_hot = Tensor::<3>::from_data(TensorData::new(one_hot, [n, stoch, classes]), &device);
    (one_hot + probs.clone() - probs.detach()).reshape([n, stoch * classes])
}
