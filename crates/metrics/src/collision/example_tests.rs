//! Example tests of the exact collision test: a straight line on both sides of a box's face,
//! crossings before and after the UAV passes, the held centre, a 1000 s plan, invalid input,
//! low-degree splines and merged reports.

use super::tests::{check_against_samples, sample};
use super::*;
use cgd_scenario::distribution::fit_path;
use cgd_trajectory::{Action, InitialState, Trajectory};

fn straight(t_final_s: f64, goal: Vector3<f64>) -> BSpline<3> {
    Trajectory::from_action(
        &InitialState::at_rest(),
        &Action {
            free_position: [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| goal * f),
            free_yaw: [0.0; 6],
            t_final_s,
        },
    )
    .unwrap()
    .position
}

/// When the straight line's x crosses `x_m` (x is increasing), by bisection on de Boor.
fn time_at_x(position: &BSpline<3>, x_m: f64) -> f64 {
    let (mut low, mut high) = (0.0, position.t_final_s());
    for _ in 0..200 {
        let middle = 0.5 * (low + high);
        if position.value(middle).x < x_m {
            low = middle;
        } else {
            high = middle;
        }
    }
    0.5 * (low + high)
}

#[test]
fn straight_line_on_both_sides_of_the_box_boundary() {
    let line = straight(3.0, Vector3::new(3.0, 0.0, 0.0));
    let size = Vector3::new(1.0, 1.0, 1.0);
    // face at y = −0.01: inside by 0.01 m while x is in (1, 2)
    let hit = exact_collision(&line, &Obstacle::fixed(Vector3::new(1.5, 0.49, 0.0), size));
    assert!(hit.collision);
    let (enter_s, leave_s) = (time_at_x(&line, 1.0), time_at_x(&line, 2.0));
    assert!(
        (hit.first_inside_s.unwrap() - enter_s).abs() < 1e-9,
        "{hit:?} vs {enter_s}"
    );
    assert!(
        (hit.time_inside_s - (leave_s - enter_s)).abs() < 2e-9,
        "{hit:?}"
    );
    assert!((hit.max_penetration_m - 0.01).abs() < 1e-12, "{hit:?}");
    assert_eq!(hit.min_clearance_m, 0.0);
    // face at y = +0.01: a miss by 0.01 m
    let miss = exact_collision(&line, &Obstacle::fixed(Vector3::new(1.5, 0.51, 0.0), size));
    assert!(!miss.collision);
    assert_eq!(miss.first_inside_s, None);
    assert_eq!(miss.time_inside_s, 0.0);
    assert_eq!(miss.max_penetration_m, 0.0);
    assert!((miss.min_clearance_m - 0.01).abs() < 1e-12, "{miss:?}");
    // face exactly on the line: touching is not a collision, clearance 0
    let touch = exact_collision(&line, &Obstacle::fixed(Vector3::new(1.5, 0.5, 0.0), size));
    assert!(!touch.collision, "{touch:?}");
    assert!(touch.min_clearance_m.abs() < 1e-15, "{touch:?}");
    // a box beyond the end of the line: clearance to its near face
    let ahead = exact_collision(&line, &Obstacle::fixed(Vector3::new(4.0, 0.0, 0.0), size));
    assert!(
        !ahead.collision && (ahead.min_clearance_m - 0.5).abs() < 1e-12,
        "{ahead:?}"
    );
}

#[test]
fn moving_obstacle_crossing_only_after_the_uav_passed() {
    let line = straight(3.0, Vector3::new(3.0, 0.0, 0.0));
    let size = Vector3::new(1.0, 1.0, 1.0);
    // sweeps down onto the path, reaching it at t = 9 s, long after the UAV has gone
    let late = Obstacle {
        inflated_size: size,
        path: fit_path(|t| Vector3::new(1.5, 5.0 - 0.5 * t, 0.0)).unwrap(),
        growth: cgd_scenario::Growth::NONE,
    };
    let report = exact_collision(&line, &late);
    assert!(!report.collision, "{report:?}");
    // at t = 3 the UAV is at (3, 0, 0), the box spans x ≤ 2, y ≥ 3: distance √(1 + 9)
    let sampled = sample(&line, &late, 1e-5);
    assert!(report.min_clearance_m <= sampled.min_distance_m + 1e-12);
    assert!(
        report.min_clearance_m >= sampled.min_distance_m - 1e-4,
        "{report:?}"
    );
    assert!(report.min_clearance_m > 3.0);
    // the same path, flown slowly enough that the UAV is still over the box at 9 s
    let slow = straight(20.0, Vector3::new(3.0, 0.0, 0.0));
    let (enter_s, leave_s) = (time_at_x(&slow, 1.0), time_at_x(&slow, 2.0));
    assert!(enter_s < 9.0 && leave_s > 9.0, "{enter_s} {leave_s}");
    let crossing = check_against_samples(&slow, &late, 1e-3).unwrap();
    assert!(crossing.collision);
    let first_s = crossing.first_inside_s.unwrap();
    assert!((first_s - 9.0).abs() < 1e-9, "{crossing:?}");
    assert!(
        (crossing.time_inside_s - (leave_s - 9.0)).abs() < 1e-8,
        "{crossing:?}"
    );
    // sitting on the path at planning time, drifting off slowly: enters where x = 1
    let early = Obstacle {
        inflated_size: size,
        path: fit_path(|t| Vector3::new(1.5, 0.2 * t, 0.0)).unwrap(),
        growth: cgd_scenario::Growth::NONE,
    };
    let report = check_against_samples(&line, &early, 1e-3).unwrap();
    assert!((report.first_inside_s.unwrap() - time_at_x(&line, 1.0)).abs() < 1e-9);
}

#[test]
fn beyond_the_obstacle_horizon_the_centre_is_held() {
    // the box arrives on the path at 10 s and stays; the UAV passes it at 12–14 s
    let line = straight(20.0, Vector3::new(6.0, 0.0, 0.0));
    let arriving = Obstacle {
        inflated_size: Vector3::new(1.0, 1.0, 1.0),
        path: fit_path(|t| Vector3::new(4.0, 10.0 - t, 0.0)).unwrap(),
        growth: cgd_scenario::Growth::NONE,
    };
    let report = check_against_samples(&line, &arriving, 1e-3).unwrap();
    assert!(report.collision);
    let enter_s = time_at_x(&line, 3.5).max(9.5);
    assert!(
        (report.first_inside_s.unwrap() - enter_s).abs() < 1e-8,
        "{report:?} {enter_s}"
    );
}

#[test]
fn a_thousand_second_plan_stays_exact() {
    let points: Vec<Vector3<f64>> = (0..10)
        .map(|i| {
            let f = i as f64;
            Vector3::new(100.0 * f, 30.0 * (0.7 * f).sin(), 5.0 * (0.3 * f).cos())
        })
        .collect();
    let position = BSpline::new(3, 1000.0, points).unwrap();
    for t_s in [3.0, 250.0, 777.7] {
        let center = position.value(t_s) + Vector3::new(0.0, 0.3, -0.2);
        let obstacle = Obstacle::fixed(center, Vector3::new(2.0, 1.0, 1.5));
        let report = check_against_samples(&position, &obstacle, 1e-3).unwrap();
        assert!(
            report.collision && report.first_inside_s.unwrap() < t_s,
            "{report:?}"
        );
    }
}

#[test]
fn non_finite_input_is_a_collision_and_never_hangs() {
    let line = straight(3.0, Vector3::new(3.0, 0.0, 0.0));
    let size = Vector3::new(1.0, 1.0, 1.0);
    let far = Obstacle::fixed(Vector3::new(1.5, 30.0, 0.0), size);
    assert!(!exact_collision(&line, &far).collision);
    let mut broken = line.clone();
    broken.control_points_mut()[4].y = f64::NAN;
    assert_eq!(
        try_exact_collision(&broken, &far),
        Err(ExactCollisionError::NonFinite("trajectory control point"))
    );
    assert_eq!(
        exact_collision(&broken, &far),
        CollisionReport::undecided(3.0)
    );
    assert!(exact_collision(&broken, &far).collision);
    let mut moving = far.clone();
    moving.path.control_points_mut()[9].x = f64::INFINITY;
    assert!(matches!(
        try_exact_collision(&line, &moving),
        Err(ExactCollisionError::NonFinite(_))
    ));
    let mut sized = far.clone();
    sized.inflated_size.z = f64::NAN;
    assert!(exact_collision(&line, &sized).collision);
    sized.inflated_size.z = -1.0;
    assert!(matches!(
        try_exact_collision(&line, &sized),
        Err(ExactCollisionError::NegativeSize(_))
    ));
    // overflowing but finite input is refused too
    let mut huge = line.clone();
    huge.control_points_mut()[5].x = 1e308;
    huge.control_points_mut()[6].x = -1e308;
    assert!(exact_collision(&huge, &far).collision);
    // a quartic is beyond the polynomial capacity: refused, reported as a collision
    let quartic = BSpline::new(4, 3.0, line.control_points().to_vec()).unwrap();
    assert_eq!(
        try_exact_collision(&quartic, &far),
        Err(ExactCollisionError::DegreeTooHigh {
            which: "trajectory",
            degree: 4
        })
    );
    assert!(exact_collision(&quartic, &far).collision);
    // a zero-size box can never be entered, only touched
    let flat = Obstacle::fixed(Vector3::new(1.5, 0.0, 0.0), Vector3::new(0.0, 1.0, 1.0));
    let report = try_exact_collision(&line, &flat).unwrap();
    assert!(
        !report.collision && report.min_clearance_m < 1e-12,
        "{report:?}"
    );
}

#[test]
fn lower_degree_splines_work_too() {
    let points = vec![
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(1.0, 0.4, 0.0),
        Vector3::new(2.0, -0.3, 0.2),
        Vector3::new(3.0, 0.0, 0.0),
    ];
    let obstacle = Obstacle::fixed(Vector3::new(1.2, 0.0, 0.0), Vector3::new(0.6, 0.6, 0.6));
    for degree in [1, 2] {
        let spline = BSpline::new(degree, 2.0, points.clone()).unwrap();
        let report = check_against_samples(&spline, &obstacle, 1e-4).unwrap();
        assert!(report.collision, "degree {degree}: {report:?}");
    }
}

#[test]
fn merge_combines_obstacles() {
    let line = straight(3.0, Vector3::new(3.0, 0.0, 0.0));
    let size = Vector3::new(1.0, 1.0, 1.0);
    let first = exact_collision(&line, &Obstacle::fixed(Vector3::new(1.0, 0.0, 0.0), size));
    let second = exact_collision(&line, &Obstacle::fixed(Vector3::new(1.5, 0.2, 0.0), size));
    let miss = exact_collision(&line, &Obstacle::fixed(Vector3::new(1.5, 0.7, 0.0), size));
    assert_eq!(CollisionReport::CLEAR.merge(miss), miss);
    assert_eq!(miss.merge(CollisionReport::none()), miss);
    let all = [first, second, miss]
        .into_iter()
        .fold(CollisionReport::CLEAR, CollisionReport::merge);
    assert!(all.collision);
    assert_eq!(all.first_inside_s, first.first_inside_s);
    // overlapping boxes: their times add
    assert_eq!(
        all.time_inside_s,
        first.time_inside_s + second.time_inside_s
    );
    assert_eq!(
        all.max_penetration_m,
        first.max_penetration_m.max(second.max_penetration_m)
    );
    assert_eq!(all.min_clearance_m, 0.0);
    assert!((miss.min_clearance_m - 0.2).abs() < 1e-12);
    let json = serde_json::to_string(&first).unwrap();
    assert_eq!(
        serde_json::from_str::<CollisionReport>(&json).unwrap(),
        first
    );
}
