//! What the trainer's integration tests share.

use tenon_agent::network::{ConvLayer, NetworkConfig};
use tenon_agent::trainer::{DemoPolicy, TrainConfig};

/// `fast` shrunk to a test: a tiny network, a small replay, no demonstrations, evaluations or
/// periodic checkpoints.
pub fn tiny(total_steps: u64) -> TrainConfig {
    let mut c = TrainConfig::fast();
    c.total_steps = total_steps;
    c.learning_starts = 40;
    c.batch_size = 8;
    c.train_every = 1;
    c.target_update_steps = 30;
    c.epsilon.decay_steps = 200;
    c.replay.capacity = 500;
    c.checkpoint_every_steps = 10_000;
    c.eval_every_steps = 0;
    c.demo_episodes = 0;
    // The blind spiral and no teacher steps unless a test asks: its demonstration episodes
    // then run past the 40-step stop.
    c.demo_policy = DemoPolicy::Spiral;
    c.teacher_step_fraction = 0.0;
    c.learner.network = NetworkConfig {
        conv: vec![
            ConvLayer {
                channels: 4,
                kernel: 8,
                stride: 4,
            },
            ConvLayer {
                channels: 4,
                kernel: 4,
                stride: 4,
            },
        ],
        image_features: 16,
        hidden: vec![16],
        ..NetworkConfig::fast()
    };
    c
}
