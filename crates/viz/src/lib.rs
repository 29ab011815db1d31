//! Plots (PNG or SVG, by extension) of trajectories, loss curves and cost distributions, and
//! Foxglove scenes (`foxglove.SceneUpdate` as JSON) in MCAP files, for browsing plans and data
//! sets.

pub mod foxglove;
pub mod plot;

pub use foxglove::{scene_update, scene_update_at, write_plan_mcap};
pub use plot::{plot_cost_distributions, plot_loss_curve, plot_trajectories, ImageFormat, LossRow};

/// Errors of the viz crate; each names the file it concerns.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: unsupported image format (use a .png or .svg extension)")]
    UnsupportedFormat { path: String },
    #[error("{path}: drawing failed: {message}")]
    Draw { path: String, message: String },
    #[error("{path}: writing the MCAP failed: {message}")]
    Mcap { path: String, message: String },
    #[error("invalid plan: {0}")]
    Plan(String),
    #[error("font: {0}")]
    Font(String),
}

#[cfg(test)]
pub(crate) mod test_support {
    //! A scenario and a few trajectories around its obstacle, for the tests.
    use cgd_scenario::{Distribution, DistributionConfig, Scenario};
    use cgd_trajectory::{Action, Trajectory};
    use nalgebra::Vector3;

    pub fn sample_scenario() -> Scenario {
        DistributionConfig::default()
            .sample(Distribution::Id, 3)
            .unwrap()
    }

    /// Three trajectories to the goal: straight, bending to +y, bending to +z.
    pub fn sample_trajectories(scenario: &Scenario) -> Vec<Trajectory> {
        let goal = scenario.goal;
        [
            Vector3::zeros(),
            Vector3::new(0.0, 0.8, 0.0),
            Vector3::new(0.0, 0.0, 0.8),
        ]
        .iter()
        .map(|bend| {
            let mut free_position = [Vector3::zeros(); 5];
            for (k, p) in free_position.iter_mut().enumerate() {
                let s = (k as f64 + 1.0) / 5.0;
                *p = goal * s + bend * (4.0 * s * (1.0 - s));
            }
            let action = Action {
                free_position,
                free_yaw: [0.0; 6],
                t_final_s: 2.0 + bend.norm(),
            };
            Trajectory::from_action(&scenario.start, &action).unwrap()
        })
        .collect()
    }
}
