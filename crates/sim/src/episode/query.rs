//! The agent-frame query of one replanning instant ([`agent_scenario`]): the world-aligned
//! frame, the predicted boxes in it, the local goal and the start state.

use super::*;

/// The agent-frame scenario of one query in the world-aligned frame at `p` (the quarter turn
/// nearest the UAV's yaw): the predicted boxes, the local goal (moved back toward the UAV while
/// inside a predicted box) and the state, its yaw relative to the frame; `Err` names the
/// fallback (`no_clear_local_goal`, `invalid_agent_scenario`). The local goal lies toward the
/// goal, or along `detour_world` (a unit direction: routing around) as far as the goal would.
pub(super) fn agent_scenario(
    world: &World,
    config: &LoopConfig,
    p: Vector3<f64>,
    state: &InitialState,
    predicted_world: &[Obstacle],
    detour_world: Option<&Vector3<f64>>,
) -> Result<(AgentFrame, Scenario), &'static str> {
    let frame = AgentFrame::world_aligned(p, state.yaw);
    let obstacles: Vec<Obstacle> = predicted_world
        .iter()
        .map(|o| Obstacle {
            inflated_size: match config.agent_box {
                AgentBox::Bounding => frame.bounding_size(&o.inflated_size),
                AgentBox::Same => o.inflated_size,
            },
            path: frame.path_to_agent(&o.path),
            growth: match config.agent_box {
                // a growth vector maps as a box's half sides do
                AgentBox::Bounding => Growth {
                    speed_m_s: frame.bounding_size(&o.growth.speed_m_s),
                    acceleration_m_s2: frame.bounding_size(&o.growth.acceleration_m_s2),
                },
                AgentBox::Same => o.growth,
            },
        })
        .collect();
    let to_goal = world.goal - p;
    let distance = to_goal.norm();
    let local_world = match detour_world {
        Some(direction) => p + direction * distance.min(config.local_goal_m),
        None if distance <= config.local_goal_m => world.goal,
        None => p + to_goal * (config.local_goal_m / distance),
    };
    let mut goal = frame.point_to_agent(&local_world);
    let direction = goal / goal.norm().max(1e-12);
    let mut reach = goal.norm();
    // the scenario validator's goal rule: the boxes at 0 and 10 s, without their growth (a
    // grown box swallows any goal in time; the commit rule's hover test decides that); and a
    // growing box at about when a plan would arrive (the observed window's time for a goal
    // that far: 2 |goal| / v_max within [1, 10] s), where no plan could end
    let arrival_s = |g: &Vector3<f64>| {
        (2.0 * g.norm() / world.limits.velocity)
            .clamp(OBSERVED_WINDOW_BOUNDS_S[0], OBSERVED_WINDOW_BOUNDS_S[1])
    };
    let blocked = |g: &Vector3<f64>| {
        obstacles.iter().any(|o| {
            let known = Obstacle::new(o.inflated_size, o.path.clone());
            known.contains(g, 0.0)
                || known.contains(g, PREDICTION_HORIZON_S)
                || (!o.growth.is_none() && o.contains(g, arrival_s(g)))
        })
    };
    while blocked(&goal) {
        reach -= config.goal_backoff_step_m;
        if reach < config.goal_backoff_step_m {
            return Err("no_clear_local_goal");
        }
        goal = direction * reach;
    }
    let scenario = Scenario {
        start: InitialState {
            position: Vector3::zeros(),
            velocity: frame.vector_to_agent(&state.velocity),
            acceleration: frame.vector_to_agent(&state.acceleration),
            yaw: state.yaw - frame.yaw_rad,
            yaw_rate: state.yaw_rate,
        },
        goal,
        obstacles,
        limits: world.limits,
    };
    if scenario.validate("agent frame").is_err() {
        return Err("invalid_agent_scenario");
    }
    Ok((frame, scenario))
}

/// The directions of the detour local goals at `p` (world frame, unit), in the order they are
/// tried: for each of `config.detour_angles_deg` (smallest first), the goal's direction turned
/// by it about the world's z to the left and to the right (for a climbing direction the angle
/// between them is then smaller; none for a vertical one), and in its vertical plane up and
/// down.
pub(super) fn detour_directions(
    world: &World,
    config: &LoopConfig,
    p: &Vector3<f64>,
) -> Vec<Vector3<f64>> {
    let Some(toward) = (world.goal - p).try_normalize(1e-9) else {
        return Vec::new();
    };
    let mut angles = config.detour_angles_deg.clone();
    angles.sort_by(f64::total_cmp);
    let up = Vector3::z();
    // the vertical plane holding the goal's direction (none when it is vertical)
    let side = toward.cross(&up).try_normalize(1e-9);
    let mut out = Vec::with_capacity(4 * angles.len());
    for angle_deg in angles {
        let (sin, cos) = angle_deg.to_radians().sin_cos();
        let horizontal = Vector3::new(toward.x, toward.y, 0.0);
        // a vertical goal direction has no left and right
        let sideways: &[f64] = if horizontal.norm() > 1e-9 {
            &[1.0, -1.0]
        } else {
            &[]
        };
        for &sign in sideways {
            // about z: x' = x cos − y sin, y' = x sin + y cos (sign: left, right)
            let turned = Vector3::new(
                horizontal.x * cos - sign * horizontal.y * sin,
                sign * horizontal.x * sin + horizontal.y * cos,
                toward.z,
            );
            out.extend(turned.try_normalize(1e-9));
        }
        if let Some(side) = side {
            let lift = side.cross(&toward);
            for sign in [1.0, -1.0] {
                out.push((toward * cos + lift * (sign * sin)).normalize());
            }
        }
    }
    out
}
