//! The penalty of a fitted latent model over a dataset: φ(s,a) for every
//! row (random Fourier features of p(z|s,a) for LV-Rep-C, its class
//! probabilities for LV-Rep-D), Σ accumulated in one streaming pass of
//! batches, factored once, then b(s,a) for every row in a second pass
//! (φ is recomputed rather than held: n × m doubles would not fit for a
//! large dataset).
//!
//! Monte Carlo features draw their noise from the seed `config.seed + 1`
//! (ω and the phases use `config.seed`) on the stream of each row's index,
//! so φ of a row does not depend on the batch size or the thread count;
//! [`separation`]'s random actions come from `config.seed + 2`.

use faer::Mat;

use super::PenaltyConfig;
use super::{Accumulator, Error, FeatureMode, Gaussians, Noise, Penalty, Result, RffParams};
use crate::model::{LatentKind, LatentModel};
use crate::progress::{Progress, Task, interrupted};

/// Rows per batch of φ.
pub const BATCH_ROWS: usize = 8192;

/// φ of rows `first_row..` given as row-major `obs` and `act`.
pub fn features(
    model: &LatentModel,
    rff: Option<&(FeatureMode, RffParams)>,
    obs: &[f32],
    act: &[f32],
    first_row: u64,
) -> Result<Mat<f64>> {
    match rff {
        Some((mode, params)) => {
            let prior = model.prior_gaussian(obs, act)?;
            let g = Gaussians::new(&prior.mean, &prior.std, prior.latent_dim)?;
            let noise = Noise {
                seed: params.seed().wrapping_add(1),
                first_row,
            };
            params.features(*mode, &g, noise)
        }
        None => {
            let probs = model.prior_probs(obs, act)?;
            let m = model.z_dim();
            let n = probs.len() / m.max(1);
            Ok(Mat::from_fn(n, m, |i, j| f64::from(probs[i * m + j])))
        }
    }
}

/// (first row, φ) of every batch of [`BATCH_ROWS`] rows of `obs`/`act`,
/// in row order; stops with an error when the process is interrupted.
pub fn batches<'a>(
    model: &'a LatentModel,
    rff: Option<&'a (FeatureMode, RffParams)>,
    obs: &'a [f32],
    act: &'a [f32],
) -> impl Iterator<Item = Result<(usize, Mat<f64>)>> + 'a {
    let (od, ad) = (model.obs_dim(), model.act_dim());
    let n = obs.len() / od.max(1);
    (0..n).step_by(BATCH_ROWS).map(move |start| {
        if interrupted() {
            return Err(Error::Interrupted);
        }
        let end = (start + BATCH_ROWS).min(n);
        let phi = features(
            model,
            rff,
            &obs[start * od..end * od],
            &act[start * ad..end * ad],
            start as u64,
        )?;
        Ok((start, phi))
    })
}

/// Calls `f(φ)` for every batch of the rows in `obs`/`act`, advancing
/// `task` by the rows done.
fn for_batches(
    model: &LatentModel,
    rff: Option<&(FeatureMode, RffParams)>,
    obs: &[f32],
    act: &[f32],
    task: &dyn Task,
    mut f: impl FnMut(Mat<f64>) -> Result<()>,
) -> Result<()> {
    for batch in batches(model, rff, obs, act) {
        let (_, phi) = batch?;
        let rows = phi.nrows() as u64;
        f(phi)?;
        task.inc(rows);
    }
    Ok(())
}

/// Σ of `model`'s φ (features `rff`) over every (obs, action) row,
/// factored with `lambda`: the penalty with `alpha` and `form`.
fn accumulate(
    model: &LatentModel,
    rff: Option<(FeatureMode, RffParams)>,
    (lambda, alpha, form): (f64, f64, super::PenaltyForm),
    obs: &[f32],
    act: &[f32],
    progress: &dyn Progress,
) -> Result<Penalty> {
    let m = rff
        .as_ref()
        .map_or(model.z_dim(), |(_, p)| p.num_features());
    let n = obs.len() / model.obs_dim().max(1);
    let mut acc = Accumulator::new(m);
    let task = progress.task("Σ = Σ φφᵀ + λI", Some(n as u64));
    for_batches(model, rff.as_ref(), obs, act, task.as_ref(), |phi| {
        acc.add(phi.as_ref())
    })?;
    task.finish();
    Ok(Penalty {
        factor: acc.finish(lambda)?,
        alpha,
        form,
        rff,
    })
}

/// Σ over every (obs, action) row, its factor, and b at every row, in row
/// order.
pub fn fit(
    model: &LatentModel,
    obs: &[f32],
    act: &[f32],
    config: &PenaltyConfig,
    progress: &dyn Progress,
) -> Result<(Penalty, Vec<f64>)> {
    let penalty = sigma(model, obs, act, config, progress)?;
    let b = query(model, &penalty, obs, act, progress)?;
    Ok((penalty, b))
}

/// [`fit`] without b: Σ over every (obs, action) row and its factor.
pub fn sigma(
    model: &LatentModel,
    obs: &[f32],
    act: &[f32],
    config: &PenaltyConfig,
    progress: &dyn Progress,
) -> Result<Penalty> {
    config.validate()?;
    let rff = match model.kind() {
        LatentKind::Gaussian => Some((
            config.features,
            RffParams::from_config(config, model.z_dim())?,
        )),
        LatentKind::Categorical => None,
    };
    let scalars = (config.lambda, config.alpha, config.form);
    accumulate(model, rff, scalars, obs, act, progress)
}

/// The penalty `template` would be for `model`: Σ of this model's φ with
/// `template`'s random features, λ, α and form (`train` recomputes it as
/// the latent model moves).
pub fn refit(
    model: &LatentModel,
    template: &Penalty,
    obs: &[f32],
    act: &[f32],
    progress: &dyn Progress,
) -> Result<Penalty> {
    let scalars = (template.factor.lambda(), template.alpha, template.form);
    accumulate(model, template.rff.clone(), scalars, obs, act, progress)
}

/// b(s,a) of a stored penalty at every (obs, action) row.
pub fn query(
    model: &LatentModel,
    penalty: &Penalty,
    obs: &[f32],
    act: &[f32],
    progress: &dyn Progress,
) -> Result<Vec<f64>> {
    query_as("b(s,a)", model, penalty, obs, act, progress)
}

/// [`query`] under its progress label.
fn query_as(
    label: &str,
    model: &LatentModel,
    penalty: &Penalty,
    obs: &[f32],
    act: &[f32],
    progress: &dyn Progress,
) -> Result<Vec<f64>> {
    let n = obs.len() / model.obs_dim().max(1);
    let mut b = Vec::with_capacity(n);
    let task = progress.task(label, Some(n as u64));
    for_batches(
        model,
        penalty.rff.as_ref(),
        obs,
        act,
        task.as_ref(),
        |phi| {
            b.extend(penalty.b(phi.as_ref())?);
            Ok(())
        },
    )?;
    task.finish();
    Ok(b)
}

/// How far b singles out actions the data lacks: b at actions drawn
/// uniformly from an action box, at the data's own states, against b at
/// the data's actions. A penalty that cannot tell the two apart
/// (`fraction_above` near 0.5, `mean_ratio` near 1) keeps no policy in the
/// data's support, whatever its weight.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Separation {
    /// Mean b at the random actions over mean b at the data's.
    pub mean_ratio: f64,
    /// The fraction of rows whose random action has the larger b.
    pub fraction_above: f64,
}

/// Each action dimension's (minimum, maximum) over the rows of `act`.
pub fn action_range(act: &[f32], act_dim: usize) -> (Vec<f32>, Vec<f32>) {
    let d = act_dim.max(1);
    let (mut lo, mut hi) = (vec![f32::INFINITY; d], vec![f32::NEG_INFINITY; d]);
    for a in act.chunks_exact(d) {
        for (j, &x) in a.iter().enumerate() {
            (lo[j], hi[j]) = (lo[j].min(x), hi[j].max(x));
        }
    }
    (lo, hi)
}

/// [`Separation`] of `penalty` over the rows `obs`/`act`, whose b is `b`,
/// with the random actions drawn uniformly in `[lo, hi]` from the seed
/// `seed + 2` (`seed`: the penalty config's).
pub fn separation(
    model: &LatentModel,
    penalty: &Penalty,
    (obs, act, b): (&[f32], &[f32], &[f64]),
    (lo, hi): (&[f32], &[f32]),
    seed: u64,
    progress: &dyn Progress,
) -> Result<Separation> {
    let random = uniform_actions(act.len(), (lo, hi), seed.wrapping_add(2));
    let b_random = query_as(
        "b(s,a) at random actions",
        model,
        penalty,
        obs,
        &random,
        progress,
    )?;
    let above = b_random.iter().zip(b).filter(|(r, d)| r > d).count();
    Ok(Separation {
        mean_ratio: b_random.iter().sum::<f64>() / b.iter().sum::<f64>(),
        fraction_above: above as f64 / b.len().max(1) as f64,
    })
}

/// `len` values, row after row of `lo.len()` dimensions, each uniform in
/// its `[lo, hi]`.
fn uniform_actions(len: usize, (lo, hi): (&[f32], &[f32]), seed: u64) -> Vec<f32> {
    use rand::{RngExt, SeedableRng};
    let d = lo.len().max(1);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..len)
        .map(|i| lo[i % d] + (hi[i % d] - lo[i % d]) * rng.random::<f32>())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::tests::{linear_gaussian_with, small};
    use crate::progress::NoProgress;

    /// b at random actions of the box [-1, 1]² must be well above b at the
    /// logged actions, which cover [-0.2, 0.2]² (both latent kinds).
    fn random_actions_are_penalised_more(kind: LatentKind) {
        let (data, meta) = linear_gaussian_with(40, 50, 5, 0.2);
        let model = crate::model::fit(&data, &meta, &small(kind), &NoProgress)
            .unwrap()
            .model;
        let config = PenaltyConfig::default();
        let (penalty, b) = fit(&model, &data.obs, &data.action, &config, &NoProgress).unwrap();
        assert_eq!(b.len(), data.len());
        assert!(b.iter().all(|x| x.is_finite() && *x >= 0.0));
        // The second pass and a stand-alone query agree bit for bit.
        let again = query(&model, &penalty, &data.obs, &data.action, &NoProgress).unwrap();
        assert_eq!(b, again);

        // Logged actions cover [-0.2, 0.2]²; actions drawn uniformly from
        // the whole box [-1, 1]² are mostly far from the data.
        let unit = ([-1.0f32; 2], [1.0f32; 2]);
        let sep = separation(
            &model,
            &penalty,
            (&data.obs, &data.action, &b),
            (&unit.0, &unit.1),
            9,
            &NoProgress,
        )
        .unwrap();
        // The direct computation, on the same random actions.
        let random = uniform_actions(data.action.len(), (&unit.0, &unit.1), 11);
        assert!(random.iter().all(|x| (-1.0..=1.0).contains(x)));
        assert!(random.iter().filter(|x| x.abs() > 0.2).count() > random.len() / 2);
        let b_random = query(&model, &penalty, &data.obs, &random, &NoProgress).unwrap();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let above = b_random.iter().zip(&b).filter(|(r, d)| r > d).count();
        let ratio = mean(&b_random) / mean(&b);
        assert!(
            (sep.mean_ratio - ratio).abs() <= 1e-12 * ratio,
            "{sep:?} against {ratio}"
        );
        assert_eq!(sep.fraction_above, above as f64 / b.len() as f64);
        eprintln!("{kind:?}: {sep:?}");
        assert!(
            sep.mean_ratio > 3.0 && sep.fraction_above > 0.8,
            "{kind:?}: b at random actions must be well above b at logged ones: {sep:?}"
        );
    }

    #[test]
    fn action_range_is_per_dimension() {
        let act = [0.5f32, -1.0, -0.25, 2.0, 0.0, 0.0];
        assert_eq!(action_range(&act, 2), (vec![-0.25, -1.0], vec![0.5, 2.0]));
    }

    #[test]
    fn random_actions_are_penalised_more_gaussian() {
        random_actions_are_penalised_more(LatentKind::Gaussian);
    }

    #[test]
    fn random_actions_are_penalised_more_categorical() {
        random_actions_are_penalised_more(LatentKind::Categorical);
    }

    #[test]
    fn a_query_of_the_first_rows_gives_their_b_from_the_fit() {
        let (data, meta) = linear_gaussian_with(4, 50, 2, 1.0);
        let config = small(LatentKind::Gaussian);
        let model = crate::model::fit(&data, &meta, &config, &NoProgress)
            .unwrap()
            .model;
        let pc = PenaltyConfig {
            features: FeatureMode::MonteCarlo,
            ..Default::default()
        };
        let (penalty, b) = fit(&model, &data.obs, &data.action, &pc, &NoProgress).unwrap();
        // Monte Carlo noise follows the row index, so the first 100 rows
        // queried on their own get the b the fit gave them.
        let od = model.obs_dim();
        let ad = model.act_dim();
        let head = query(
            &model,
            &penalty,
            &data.obs[..100 * od],
            &data.action[..100 * ad],
            &NoProgress,
        )
        .unwrap();
        assert_eq!(head, b[..100]);
    }
}
