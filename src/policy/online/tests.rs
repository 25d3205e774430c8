//! The order of an `lvrep` step: the SAC update reads φ of the target
//! latent network from before the step's ELBO update, which runs beside it.

use super::*;
use crate::env::EnvId;

/// A small `lvrep` run on Hopper-v5 (learned random features, so the
/// critics also see the prior's moments).
fn small() -> OnlineConfig {
    let mut c = OnlineConfig {
        algo: OnlineAlgo::Lvrep,
        start_steps: 40,
        batch_size: 16,
        actor_hidden: vec![16],
        critic_hidden: vec![16],
        learn_features: true,
        ..OnlineConfig::default()
    };
    c.model.hidden = vec![16];
    c.model.latent_dim = 4;
    c.penalty.num_features = 16;
    c.penalty.length_scale = 2.0;
    c
}

/// A run that has taken `start_steps + 1` environment steps (no update yet).
fn filled(c: &OnlineConfig) -> Run<'_> {
    let spec = crate::sim::env_spec(EnvId::HopperV5).expect("Hopper-v5");
    let device = crate::model::inference_device().autodiff();
    let mut run = Run::new(&spec, c, device, 1).expect("a run");
    let mut env = Env::new(EnvId::HopperV5).expect("Hopper-v5");
    let mut obs = None;
    while run.step <= c.start_steps {
        let o = obs.take().unwrap_or_else(|| env.reset(&mut run.rngs.reset));
        obs = run.env_step(&mut env, o).expect("a step");
    }
    run
}

/// Two steps by hand, the ELBO update before (`elbo_first`) or after the
/// SAC update on φ; returns the sums of the SAC losses and the ELBOs.
fn by_hand(run: &mut Run, elbo_first: bool) -> [f64; 6] {
    let c = run.config;
    let mut l = Latent::start(c, &run.spec, &run.buffer, &run.device).expect("latent");
    let mut sums = [0.0; 6];
    for _ in 0..2 {
        let table = Table::view(&run.buffer, &run.not_done);
        let b = train::batch(
            &table,
            None,
            c.batch_size,
            c.batch_size,
            &mut run.rngs.batch,
            &run.device,
        );
        let elbo = |l: &mut Latent| {
            let e = l
                .trainer
                .update(
                    &run.buffer,
                    c.feature_updates_per_step,
                    c.batch_size,
                    c.latent_tau,
                )
                .expect("ELBO step");
            l.features.set_networks(l.trainer.target());
            e
        };
        let e = if elbo_first { elbo(&mut l) } else { f64::NAN };
        let losses = run
            .sac
            .update(
                &mut run.actor,
                &run.frame,
                b,
                &l.features,
                &run.hp,
                &mut run.rngs.noise,
                &run.device,
            )
            .expect("SAC update");
        let e = if elbo_first { e } else { elbo(&mut l) };
        for (s, x) in sums.iter_mut().zip(losses.into_iter().take(5).chain([e])) {
            *s += x;
        }
    }
    sums
}

#[test]
fn the_sac_update_reads_the_target_network_from_before_the_elbo_update() {
    let c = small();
    crate::model::on_one_thread(|| {
        let mut run = filled(&c);
        run.update().expect("update");
        run.update().expect("update");
        let overlapped = run.window.sums;

        let mut after = filled(&c);
        let lagged = by_hand(&mut after, false);
        assert_eq!(
            overlapped.map(f64::to_bits),
            lagged.map(f64::to_bits),
            "{overlapped:?} against {lagged:?}"
        );
        assert_eq!(
            run.actor.tensors().expect("actor"),
            after.actor.tensors().expect("actor")
        );

        // The test tells the orders apart: ELBO first gives another run.
        let mut before = filled(&c);
        let sequential = by_hand(&mut before, true);
        assert_ne!(overlapped[0].to_bits(), sequential[0].to_bits());
        assert_eq!(
            overlapped[5].to_bits(),
            sequential[5].to_bits(),
            "the same ELBO steps"
        );
    });
}
