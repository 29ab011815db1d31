//! Tests of the exact collision test: windows and held end points, and property tests of
//! fixed and growing boxes against a 1 ms sampled check (they use the private interval helpers).

use super::*;
use cgd_scenario::distribution::fit_path;
use cgd_trajectory::{Action, InitialState, PiecewisePolynomial, Trajectory};
use proptest::prelude::*;
use proptest::test_runner::TestCaseError;

#[test]
fn window_matches_a_shifted_obstacle_and_holds_the_end_point() {
    // A line crossing x = 2 at 3 m/s²-free speed; the obstacle sweeps along y.
    let position = BSpline::new(
        3,
        4.0,
        (0..10)
            .map(|k| Vector3::new(k as f64 * 0.4, 0.0, 0.0))
            .collect(),
    )
    .unwrap();
    let moving = |shift_s: f64| Obstacle {
        inflated_size: Vector3::repeat(1.0),
        path: fit_path(move |t| Vector3::new(2.0, 3.0 - (t + shift_s), 0.0)).unwrap(),
        growth: cgd_scenario::Growth::NONE,
    };
    // the whole window with offset 0 is the plain test
    let plain = exact_collision(&position, &moving(0.0));
    let whole = exact_collision_window(
        &position,
        &moving(0.0),
        &CollisionWindow::whole(position.t_final_s()),
    );
    assert_eq!(plain, whole);
    // an offset of 1.5 s on the obstacle's clock equals an obstacle fitted 1.5 s later
    // (lines are fitted exactly)
    let window = CollisionWindow {
        obstacle_time_offset_s: 1.5,
        from_s: 0.0,
        until_s: 4.0,
    };
    let shifted = exact_collision_window(&position, &moving(0.0), &window);
    let refit = exact_collision(&position, &moving(1.5));
    assert_eq!(shifted.collision, refit.collision);
    let (a, b) = (
        shifted.first_inside_s.unwrap(),
        refit.first_inside_s.unwrap(),
    );
    assert!((a - b).abs() < 1e-9, "{a} {b}");
    assert!((shifted.time_inside_s - refit.time_inside_s).abs() < 1e-9);
    // a window that stops before the crossing sees none; one that starts inside sees it
    // from its start
    let early = CollisionWindow {
        until_s: a - 0.01,
        ..window
    };
    assert!(!exact_collision_window(&position, &moving(0.0), &early).collision);
    let late = CollisionWindow {
        from_s: a + 0.01,
        until_s: a + 0.02,
        ..window
    };
    let r = exact_collision_window(&position, &moving(0.0), &late);
    assert!(r.collision && (r.first_inside_s.unwrap() - (a + 0.01)).abs() < 1e-12);
    // beyond t_final the end point (3.6, 0, 0) is held: a static box there collides only
    // in the held stretch
    let parked = Obstacle::fixed(Vector3::new(3.6, 0.0, 0.0), Vector3::repeat(0.2));
    let hold = CollisionWindow {
        obstacle_time_offset_s: 0.0,
        from_s: 0.0,
        until_s: 6.0,
    };
    let r = exact_collision_window(&position, &parked, &hold);
    assert!(r.collision);
    assert!(r.time_inside_s > 2.0 - 1e-9, "{r:?}");
    // refused windows are collisions (undecided)
    let bad = CollisionWindow {
        from_s: 1.0,
        until_s: 1.0,
        ..hold
    };
    assert!(try_exact_collision_window(&position, &parked, &bad).is_err());
}

/// What a dense sampled check sees, on the grid `k dt` (and `t_final`).
pub(super) struct Sampled {
    pub(super) first_inside_s: Option<f64>,
    pub(super) inside_samples: usize,
    pub(super) transitions: usize,
    pub(super) min_distance_m: f64,
    /// max over inside samples of min_i (h_i − |r_i|); −∞ if none
    pub(super) max_depth_m: f64,
}

pub(super) fn sample(position: &BSpline<3>, obstacle: &Obstacle, dt_s: f64) -> Sampled {
    let trajectory_poly = PiecewisePolynomial::from_spline(position);
    let obstacle_poly = PiecewisePolynomial::from_spline(&obstacle.path);
    let horizon_s = obstacle.path.t_final_s();
    let mut out = Sampled {
        first_inside_s: None,
        inside_samples: 0,
        transitions: 0,
        min_distance_m: f64::INFINITY,
        max_depth_m: f64::NEG_INFINITY,
    };
    let mut was_inside = false;
    for t_s in cgd_trajectory::sample_times(position.t_final_s(), dt_s) {
        let d = trajectory_poly.value(t_s) - obstacle_poly.value(t_s.min(horizon_s));
        let relative_m = [d.x, d.y, d.z];
        let half = obstacle.half_size_at(t_s);
        let half_size_m = [half.x, half.y, half.z];
        let inside = (0..3).all(|i| relative_m[i].abs() < half_size_m[i]);
        if inside {
            out.inside_samples += 1;
            out.first_inside_s.get_or_insert(t_s);
            out.max_depth_m = out.max_depth_m.max(depth_m(&relative_m, &half_size_m));
        }
        if inside != was_inside && t_s > 0.0 {
            out.transitions += 1;
        }
        was_inside = inside;
        out.min_distance_m = out
            .min_distance_m
            .min(distance_sq_m2(&relative_m, &half_size_m).sqrt());
    }
    out
}

/// A bound on how fast the distance to the box can change: the largest velocity control
/// point of each spline (convex hull) plus the box's fastest growth over the span.
fn relative_speed_bound(position: &BSpline<3>, obstacle: &Obstacle) -> f64 {
    let speed = |spline: &BSpline<3>| {
        spline
            .derivative()
            .control_points()
            .iter()
            .map(|v| v.norm())
            .fold(0.0, f64::max)
    };
    let g = &obstacle.growth;
    let growth_rate = (g.speed_m_s + g.acceleration_m_s2 * position.t_final_s()).norm();
    speed(position) + speed(&obstacle.path) + growth_rate
}

/// Every property the sampled check can confirm or refute.
pub(super) fn check_against_samples(
    position: &BSpline<3>,
    obstacle: &Obstacle,
    dt_s: f64,
) -> Result<CollisionReport, TestCaseError> {
    let report =
        try_exact_collision(position, obstacle).map_err(|e| TestCaseError::fail(e.to_string()))?;
    let sampled = sample(position, obstacle, dt_s);
    let lipschitz_m = relative_speed_bound(position, obstacle) * 0.5 * dt_s;
    let context = format!("{report:?} dt {dt_s}");
    prop_assert_eq!(
        report.collision,
        report.first_inside_s.is_some(),
        "{}",
        context
    );
    if let Some(sampled_first_s) = sampled.first_inside_s {
        prop_assert!(
            report.collision,
            "sampler found a point inside at {sampled_first_s}: {context}"
        );
        let first_s = report.first_inside_s.unwrap_or(f64::NAN);
        prop_assert!(
            sampled_first_s >= first_s - 1e-9,
            "sampled first {sampled_first_s}: {context}"
        );
    } else {
        // nothing sampled inside: any inside window is shorter than dt
        prop_assert!(
            report.time_inside_s <= 2.0 * dt_s,
            "sampler saw nothing: {context}"
        );
        prop_assert!(report.max_penetration_m <= lipschitz_m + 1e-12, "{context}");
    }
    if !report.collision {
        prop_assert_eq!(report.time_inside_s, 0.0);
        prop_assert_eq!(report.max_penetration_m, 0.0);
        prop_assert!(report.min_clearance_m > 0.0 || sampled.min_distance_m <= lipschitz_m);
    } else {
        prop_assert_eq!(report.min_clearance_m, 0.0);
        prop_assert!(report.time_inside_s > 0.0);
    }
    if let Some(first_s) = report.first_inside_s.filter(|&t| t > 0.0) {
        // the first instant inside lies within 1e-9 s of a face crossing
        let relative = position.value(first_s) - obstacle.center_at(first_s);
        let half = obstacle.half_size_at(first_s);
        let residual_m = (0..3)
            .map(|i| (relative[i].abs() - half[i]).abs())
            .fold(f64::INFINITY, f64::min);
        let speed_bound = relative_speed_bound(position, obstacle);
        prop_assert!(
            residual_m <= speed_bound * 1e-9 + 1e-12,
            "first_inside {first_s} is {residual_m} m from every face: {context}"
        );
    }
    if let (Some(first_s), true) = (report.first_inside_s, report.time_inside_s > 1e-6) {
        let later_s = first_s + 1e-7;
        prop_assert!(
            obstacle.contains(&position.value(later_s), later_s),
            "not inside at first_inside + 1e-7: {context}"
        );
        let earlier_s = first_s - 1e-7;
        if earlier_s > 0.0 {
            prop_assert!(
                !obstacle.contains(&position.value(earlier_s), earlier_s),
                "inside at first_inside − 1e-7: {context}"
            );
        }
    }
    // clearance: below every sample, above the sampled minimum less what can hide between
    prop_assert!(
        report.min_clearance_m <= sampled.min_distance_m + 1e-12,
        "sampled distance {}: {context}",
        sampled.min_distance_m
    );
    prop_assert!(
        report.min_clearance_m >= sampled.min_distance_m - lipschitz_m - 1e-12,
        "sampled distance {}: {context}",
        sampled.min_distance_m
    );
    // penetration: above every sampled depth, below it plus what can hide between samples
    if sampled.inside_samples > 0 {
        prop_assert!(
            report.max_penetration_m >= sampled.max_depth_m - 1e-12,
            "sampled depth {}: {context}",
            sampled.max_depth_m
        );
        prop_assert!(
            report.max_penetration_m <= sampled.max_depth_m + lipschitz_m + 1e-12,
            "sampled depth {}: {context}",
            sampled.max_depth_m
        );
    }
    // time inside: each boundary crossing costs the sampler at most one period
    let sampled_time_s = sampled.inside_samples as f64 * dt_s;
    prop_assert!(
        (report.time_inside_s - sampled_time_s).abs()
            <= dt_s * (sampled.transitions as f64 + 2.0) + 1e-9,
        "sampled time {sampled_time_s} ({} transitions): {context}",
        sampled.transitions
    );
    Ok(report)
}

fn vec3(range: f64) -> impl Strategy<Value = Vector3<f64>> {
    (-range..range, -range..range, -range..range).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

fn duration_s() -> impl Strategy<Value = f64> {
    prop_oneof![9 => 0.5..6.0f64, 1 => 9.0..14.0f64]
}

/// Random 10-point cubic splines, or trajectories from a random start state and action.
fn trajectory() -> impl Strategy<Value = BSpline<3>> {
    let free = (proptest::collection::vec(vec3(3.0), 10), duration_s())
        .prop_map(|(points, t_final_s)| BSpline::new(3, t_final_s, points).unwrap());
    let planned = (
        vec3(2.0),
        vec3(4.0),
        proptest::collection::vec(vec3(3.0), 5),
        duration_s(),
    )
        .prop_map(|(velocity, acceleration, points, t_final_s)| {
            let start = InitialState {
                velocity,
                acceleration,
                ..InitialState::at_rest()
            };
            let action = Action {
                free_position: [points[0], points[1], points[2], points[3], points[4]],
                free_yaw: [0.0; 6],
                t_final_s,
            };
            Trajectory::from_action(&start, &action).unwrap().position
        });
    prop_oneof![free, planned]
}

#[derive(Clone, Debug)]
enum Motion {
    Static,
    /// constant velocity (m/s), fitted with `fit_path`
    Linear(Vector3<f64>),
    /// random control points around the anchor
    Wild(Vec<Vector3<f64>>),
}

fn motion() -> impl Strategy<Value = Motion> {
    prop_oneof![
        Just(Motion::Static),
        vec3(1.0).prop_map(Motion::Linear),
        proptest::collection::vec(vec3(1.5), 10).prop_map(Motion::Wild),
    ]
}

/// A box near the trajectory: anchored at the position at `anchor_fraction` of the span plus
/// `offset`, moving as `motion`, sides in 0.2..3 m.
fn obstacle_near(
    position: &BSpline<3>,
    anchor_fraction: f64,
    offset: Vector3<f64>,
    size: Vector3<f64>,
    motion: &Motion,
) -> Obstacle {
    let anchor_s = anchor_fraction * position.t_final_s();
    let anchor = position.value(anchor_s) + offset;
    match motion {
        Motion::Static => Obstacle::fixed(anchor, size),
        Motion::Linear(velocity) => Obstacle {
            inflated_size: size,
            path: fit_path(|t| anchor + velocity * (t - anchor_s)).unwrap(),
            growth: cgd_scenario::Growth::NONE,
        },
        Motion::Wild(jitter) => Obstacle {
            inflated_size: size,
            path: BSpline::new(3, 10.0, jitter.iter().map(|j| anchor + j).collect()).unwrap(),
            growth: cgd_scenario::Growth::NONE,
        },
    }
}

fn size() -> impl Strategy<Value = Vector3<f64>> {
    (0.2..3.0f64, 0.2..3.0f64, 0.2..3.0f64).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(3000))]

    #[test]
    fn agrees_with_a_1_ms_sampler(
        position in trajectory(),
        anchor_fraction in 0.0..1.0f64,
        offset in vec3(1.5),
        size in size(),
        motion in motion(),
    ) {
        let obstacle = obstacle_near(&position, anchor_fraction, offset, size, &motion);
        check_against_samples(&position, &obstacle, 1e-3)?;
    }

    /// A box that grows with the prediction's age is decided as exactly as a fixed one.
    #[test]
    fn growing_boxes_agree_with_a_1_ms_sampler(
        position in trajectory(),
        anchor_fraction in 0.0..1.0f64,
        offset in vec3(2.5),
        size in size(),
        motion in motion(),
        speed in (0.0..0.6f64, 0.0..0.6f64, 0.0..0.6f64),
        acceleration in (0.0..0.4f64, 0.0..0.4f64, 0.0..0.4f64),
    ) {
        let growth = cgd_scenario::Growth {
            speed_m_s: Vector3::new(speed.0, speed.1, speed.2),
            acceleration_m_s2: Vector3::new(acceleration.0, acceleration.1, acceleration.2),
        };
        let obstacle = obstacle_near(&position, anchor_fraction, offset, size, &motion)
            .with_growth(growth);
        let grown = check_against_samples(&position, &obstacle, 1e-3)?;
        // growth only ever adds: a collision of the fixed box is one of the grown box
        let fixed = obstacle_near(&position, anchor_fraction, offset, size, &motion);
        let plain = exact_collision(&position, &fixed);
        prop_assert!(!plain.collision || grown.collision);
        prop_assert!(grown.min_clearance_m <= plain.min_clearance_m + 1e-12);
    }
}

#[test]
fn a_box_grown_to_the_trajectory_is_hit_when_it_reaches_it() {
    // hovering 2 m from a static box of half side 0.5: a growth of 0.5 m/s reaches it at
    // 3 s, of 0.5 m/s² (½ a τ²) at √6 s
    let position = BSpline::new(3, 1.0, vec![Vector3::new(2.0, 0.0, 0.0); 10]).unwrap();
    let fixed = Obstacle::fixed(Vector3::zeros(), Vector3::repeat(1.0));
    let window = CollisionWindow {
        obstacle_time_offset_s: 0.0,
        from_s: 0.0,
        until_s: 5.0,
    };
    assert!(!exact_collision_window(&position, &fixed, &window).collision);
    for (growth, expected_s) in [
        (cgd_scenario::Growth::uniform(0.5, 0.0), 3.0),
        (cgd_scenario::Growth::uniform(0.0, 0.5), 6.0f64.sqrt()),
    ] {
        let grown = fixed.clone().with_growth(growth);
        let r = exact_collision_window(&position, &grown, &window);
        let first_s = r.first_inside_s.unwrap();
        assert!(
            (first_s - expected_s).abs() < 1e-9,
            "{first_s} vs {expected_s}"
        );
        // an offset clock sees the box already grown
        let late = CollisionWindow {
            obstacle_time_offset_s: 1.0,
            ..window
        };
        let r = exact_collision_window(&position, &grown, &late);
        assert!((r.first_inside_s.unwrap() - (expected_s - 1.0)).abs() < 1e-9);
    }
    let bad = fixed.with_growth(cgd_scenario::Growth::uniform(-0.1, 0.0));
    assert!(matches!(
        try_exact_collision(&position, &bad),
        Err(ExactCollisionError::InvalidGrowth("speed_m_s"))
    ));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1500))]

    /// A face placed ±1e-4 m from the trajectory's extreme along one axis (relative to the
    /// obstacle, from a dense 0.1 ms max), the other axes centred there: a collision that
    /// only grazes, or a near miss by exactly 1e-4 m.
    #[test]
    fn grazing_boxes_agree_with_a_0_1_ms_sampler(
        position in trajectory(),
        anchor_fraction in 0.0..1.0f64,
        size in size(),
        motion in motion(),
        axis in 0..3usize,
        from_above in any::<bool>(),
        enters in any::<bool>(),
    ) {
        let dt_s = 1e-4;
        let mut obstacle = obstacle_near(&position, anchor_fraction, Vector3::zeros(), size, &motion);
        let trajectory_poly = PiecewisePolynomial::from_spline(&position);
        let obstacle_poly = PiecewisePolynomial::from_spline(&obstacle.path);
        let relative = |t_s: f64| trajectory_poly.value(t_s) - obstacle_poly.value(t_s.min(10.0));
        // the extreme of r_axis: its max when the box sits above (r ≤ −h there), else its min
        let orientation = if from_above { 1.0 } else { -1.0 };
        let (extreme_s, _) = cgd_trajectory::sample_times(position.t_final_s(), dt_s)
            .map(|t| (t, orientation * relative(t)[axis]))
            .fold((0.0, f64::NEG_INFINITY), |best, x| if x.1 > best.1 { x } else { best });
        let margin_m = if enters { 1e-4 } else { -1e-4 };
        let half_m = 0.5 * size[axis];
        // translate the path by shift: r → r − shift; wanted r_axis(t*) = ∓(h − margin)
        let r_star = relative(extreme_s);
        let mut shift = r_star;
        shift[axis] = r_star[axis] + orientation * (half_m - margin_m);
        for point in obstacle.path.control_points_mut() {
            *point += shift;
        }
        let report = check_against_samples(&position, &obstacle, dt_s)?;
        // how far the sampled extreme can lie from the true one: |r''| dt² / 8
        let acceleration_bound = |spline: &BSpline<3>| spline.nth_derivative(2).control_points()
            .iter().map(|a| a.norm()).fold(0.0, f64::max);
        let slack_m = (acceleration_bound(&position) + acceleration_bound(&obstacle.path))
            * dt_s * dt_s / 8.0 + 1e-11;
        if enters {
            prop_assert!(report.collision, "{report:?}");
            prop_assert!(report.max_penetration_m >= 1e-4 - 1e-11, "{report:?}");
        } else {
            prop_assert!(!report.collision, "{report:?}");
            prop_assert!(report.min_clearance_m <= 1e-4 + 1e-11, "{report:?}");
            prop_assert!(report.min_clearance_m >= 1e-4 - slack_m, "{report:?}");
        }
    }
}
