//! The certificate's tests: each fault named, the exact support, and certificates no
//! arithmetic can turn into a false proof (issue #30).

use super::*;
use cgd_scenario::distribution::fit_path;
use cgd_scenario::OBSTACLE_PATH_HORIZON_S;
use proptest::prelude::*;

fn line(t_final_s: f64, y_m: f64) -> BSpline<3> {
    let points = (0..10)
        .map(|i| Vector3::new(3.0 * (i as f64 / 9.0), y_m, 0.0))
        .collect();
    BSpline::new(3, t_final_s, points).unwrap()
}

fn planes_below(obstacle_top_y: f64) -> Certificate {
    Certificate {
        hull: BEZIER_HULL.into(),
        far: Vec::new(),
        planes: (0..SEGMENTS)
            .map(|segment| SegmentPlane {
                obstacle: 0,
                segment,
                normal: [0.0, 1.0, 0.0],
                offset: obstacle_top_y,
            })
            .collect(),
        growth: Vec::new(),
    }
}

#[test]
fn a_valid_certificate_passes_and_each_fault_is_named() {
    let obstacle = Obstacle::fixed(Vector3::new(1.5, 0.0, 0.0), Vector3::repeat(1.0));
    let path = line(3.0, 0.6);
    let good = planes_below(0.55);
    assert_eq!(
        verify(&good, &path, std::slice::from_ref(&obstacle)),
        Ok(())
    );
    // the plane cuts the box
    let cut = planes_below(0.45);
    assert!(matches!(
        verify(&cut, &path, std::slice::from_ref(&obstacle)),
        Err(CertificateError::ObstacleCrosses { segment: 0, .. })
    ));
    // the trajectory crosses the plane on segment 3 only
    let mut bent = path.clone();
    bent.control_points_mut()[5].y = 0.4;
    match verify(&good, &bent, std::slice::from_ref(&obstacle)) {
        Err(CertificateError::TrajectoryCrosses { segment, .. }) => {
            assert!((2..=5).contains(&segment))
        }
        other => panic!("{other:?}"),
    }
    let mut short = good.clone();
    short.planes.pop();
    assert!(matches!(
        verify(&short, &path, std::slice::from_ref(&obstacle)),
        Err(CertificateError::WrongCount { found: 6, .. })
    ));
    let mut twice = good.clone();
    twice.planes[6].segment = 5;
    assert!(matches!(
        verify(&twice, &path, std::slice::from_ref(&obstacle)),
        Err(CertificateError::Duplicate { segment: 5, .. })
    ));
    let mut nan = good.clone();
    nan.planes[2].normal = [f64::NAN, 1.0, 0.0];
    assert!(matches!(
        verify(&nan, &path, std::slice::from_ref(&obstacle)),
        Err(CertificateError::Degenerate { segment: 2, .. })
    ));
    let mut zero = good.clone();
    zero.planes[2].normal = [0.0; 3];
    zero.planes[2].offset = 0.0;
    assert!(verify(&zero, &path, std::slice::from_ref(&obstacle)).is_err());
    // two obstacles need 14 planes
    assert!(matches!(
        verify(&good, &path, &[obstacle.clone(), obstacle]),
        Err(CertificateError::WrongCount { expected: 14, .. })
    ));
}

/// The overflow of issue #30: normal components near 1.7e308 made `n·c(t)` a NaN
/// (`inf − inf`), which `f64::max` dropped, so the box's reach came out as −∞ and planes
/// passed for a line 0.2 m inside a box. Every such plane is refused now.
#[test]
fn planes_that_overflow_never_verify() {
    let obstacle = Obstacle::fixed(Vector3::new(2.0, 1.2, 0.0), Vector3::repeat(1.0));
    let inside = line(3.0, 1.0);
    let huge = 1.7e308;
    let mut certificate = planes_below(-huge);
    for plane in &mut certificate.planes {
        plane.normal = [huge, -huge, 0.0];
    }
    assert!(verify(&certificate, &inside, std::slice::from_ref(&obstacle)).is_err());
    // unscaled, that normal's reach is `inf − inf`: counted as reaching everywhere
    let track = ObstacleTrack::new(&obstacle);
    assert_eq!(
        track.support(&Vector3::new(huge, -huge, 0.0), 0.0, 1.0),
        f64::INFINITY
    );
    // a huge trajectory: its Bézier points overflow along the normal
    let mut far = line(3.0, 1.0);
    for p in far.control_points_mut() {
        p.x = 1e308;
    }
    let mut plain = planes_below(0.0);
    for plane in &mut plain.planes {
        plane.normal = [1.0, 1.0, 0.0];
    }
    assert!(verify(&plain, &far, std::slice::from_ref(&obstacle)).is_err());
}

/// A point of the path (sampled densely) strictly inside the box at the same instant.
fn sampled_collision(path: &BSpline<3>, obstacle: &Obstacle) -> bool {
    (0..=4000).any(|k| {
        let t = path.t_final_s() * k as f64 / 4000.0;
        let d = path.value(t) - obstacle.center_at(t.min(OBSTACLE_PATH_HORIZON_S));
        (0..3).all(|i| d[i].abs() < 0.5 * obstacle.inflated_size[i])
    })
}

fn hostile_number() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(1.7e308),
        Just(-1.7e308),
        Just(f64::MAX),
        Just(f64::MIN),
        Just(5e-324),
        Just(0.0),
        (-1.0..1.0f64).prop_map(|x| x * 1e300),
        (-1.0..1.0f64).prop_map(|x| x * 1e154),
        -3.0..3.0f64,
    ]
}

/// A certificate some producer cgd does not know might write: a certify-made one for a
/// clean line (`scale` applies to every plane, `offset` may replace every offset), or
/// planes of hostile numbers.
fn hostile_certificate() -> impl Strategy<Value = (u8, f64, Option<f64>, [f64; 4])> {
    (
        0u8..3,
        prop_oneof![
            (-300i32..=300).prop_map(|k| 10f64.powi(k)),
            (-1070i32..=1023).prop_map(|k| 2f64.powi(k)),
        ],
        proptest::option::of(hostile_number()),
        [
            hostile_number(),
            hostile_number(),
            hostile_number(),
            hostile_number(),
        ],
    )
}

proptest! {
    /// Whatever the planes (a valid certificate's scaled by up to 1e±300, with huge
    /// offsets, or planes of numbers near the largest double), a certificate that
    /// verifies for a line through a box does not exist: verification refuses every one
    /// when the line collides (sampled densely), and a scaled valid certificate of a
    /// clean line stays valid.
    #[test]
    fn no_certificate_verifies_a_colliding_plan(
        inside_y in -0.45f64..0.45,
        clear_y in 0.56f64..0.9,
        (kind, scale, offset, numbers) in hostile_certificate(),
    ) {
        let obstacle = Obstacle::fixed(Vector3::new(1.5, 0.0, 0.0), Vector3::repeat(1.0));
        let colliding = line(3.0, inside_y);
        prop_assert!(sampled_collision(&colliding, &obstacle));
        let clean = line(3.0, clear_y);
        let certificate = match kind {
            0 | 1 => {
                let mut c = crate::certify(&clean, std::slice::from_ref(&obstacle), 8)
                    .expect("a clean line is certified");
                for plane in &mut c.planes {
                    plane.normal = plane.normal.map(|v| v * scale);
                    plane.offset *= scale;
                }
                // scaled, a valid certificate stays valid when its numbers stay finite
                let representable = |v: &f64| v.is_finite() && (*v == 0.0 || v.abs() > 1e-290);
                if kind == 0
                    && scale > 1e-290
                    && c.planes.iter().all(|p| p.normal.iter().chain([&p.offset]).all(representable))
                {
                    prop_assert_eq!(verify(&c, &clean, std::slice::from_ref(&obstacle)), Ok(()));
                }
                if let (1, Some(d)) = (kind, offset) {
                    for plane in &mut c.planes {
                        plane.offset = d;
                    }
                }
                c
            }
            _ => Certificate {
                hull: BEZIER_HULL.into(),
                far: Vec::new(),
                planes: (0..SEGMENTS)
                    .map(|segment| SegmentPlane {
                        obstacle: 0,
                        segment,
                        normal: [numbers[0], numbers[1], numbers[2]],
                        offset: numbers[3],
                    })
                    .collect(),
                growth: Vec::new(),
            },
        };
        prop_assert!(verify(&certificate, &colliding, std::slice::from_ref(&obstacle)).is_err());
    }
}

proptest! {
    /// The exact support bounds the moving box at every sampled instant, and is attained
    /// (to sampling accuracy) by some instant.
    #[test]
    fn support_is_the_maximum_over_the_interval(
        ax in -1.0..1.0f64, ay in -1.0..1.0f64, w in 0.2..3.0f64, phase in 0.0..6.3f64,
        nx in -1.0..1.0f64, ny in -1.0..1.0f64, nz in -1.0..1.0f64,
        t0 in 0.0..11.0f64, length in 0.0..3.0f64,
    ) {
        let path = fit_path(|t| Vector3::new(
            2.0 + ax * (w * t + phase).sin(),
            ay * (0.5 * w * t).cos(),
            0.3 * t,
        )).unwrap();
        let obstacle = Obstacle { inflated_size: Vector3::new(1.0, 0.8, 0.6), path, growth: cgd_scenario::Growth::NONE };
        let track = ObstacleTrack::new(&obstacle);
        let n = Vector3::new(nx, ny, nz);
        let t1 = t0 + length;
        let support = track.support(&n, t0, t1);
        let reach = n.abs().dot(&(obstacle.inflated_size * 0.5));
        let mut sampled = f64::NEG_INFINITY;
        for k in 0..=2000 {
            let t = t0 + length * k as f64 / 2000.0;
            let x = n.dot(&obstacle.center_at(t.min(OBSTACLE_PATH_HORIZON_S))) + reach;
            prop_assert!(x <= support + 1e-9, "t {t}: {x} > {support}");
            sampled = sampled.max(x);
        }
        let speed = 10.0 * n.norm();
        prop_assert!(support <= sampled + speed * length / 2000.0 + 1e-9);
    }
}

#[test]
fn quadratic_roots_are_roots() {
    for (a, b, c) in [
        (1.0, -3.0, 2.0),
        (0.0, 2.0, -1.0),
        (1e-20, 2.0, -1.0),
        (2.0, 0.0, 1.0),
    ] {
        for r in quadratic_roots(a, b, c) {
            assert!((a * r * r + b * r + c).abs() < 1e-9, "{a} {b} {c}: {r}");
        }
    }
    assert_eq!(quadratic_roots(2.0, 0.0, 1.0).count(), 0);
    assert_eq!(quadratic_roots(1.0, -3.0, 2.0).count(), 2);
}

#[test]
fn a_growing_box_needs_a_certificate_that_states_its_growth() {
    // the plane y = 0.55 clears the static box (top at 0.5) but not once it has grown by
    // 0.1 m/s for 3 s (top at 0.8); the trajectory at y = 0.9 clears both
    let fixed = Obstacle::fixed(Vector3::new(1.5, 0.0, 0.0), Vector3::repeat(1.0));
    let grown = fixed.clone().with_growth(Growth::uniform(0.1, 0.0));
    let path = line(3.0, 0.9);
    let low = planes_below(0.55);
    assert_eq!(verify(&low, &path, std::slice::from_ref(&fixed)), Ok(()));
    // without a growth entry the certificate assumed none: refused, naming the obstacle
    let e = verify(&low, &path, std::slice::from_ref(&grown)).unwrap_err();
    assert!(
        matches!(e, CertificateError::GrowthNotCovered { obstacle: 0, .. }),
        "{e}"
    );
    // stating the growth makes the low plane fail on the last segment (box top 0.8 there)
    let mut stated = Certificate::new(low.planes.clone(), std::slice::from_ref(&grown));
    assert_eq!(stated.growth.len(), 1);
    assert!(matches!(
        verify(&stated, &path, std::slice::from_ref(&grown)),
        Err(CertificateError::ObstacleCrosses { .. })
    ));
    // a plane above the grown box (0.85) proves it, and the same certificate proves the
    // static box too (a larger assumed growth covers a smaller one)
    stated.planes = planes_below(0.85).planes;
    assert_eq!(verify(&stated, &path, std::slice::from_ref(&grown)), Ok(()));
    assert_eq!(verify(&stated, &path, std::slice::from_ref(&fixed)), Ok(()));
    // an entry smaller than the scenario's, a negative one, or one naming no obstacle: refused
    let mut smaller = stated.clone();
    smaller.growth[0].speed_m_s = [0.05, 0.1, 0.1];
    assert!(matches!(
        verify(&smaller, &path, std::slice::from_ref(&grown)),
        Err(CertificateError::GrowthNotCovered { .. })
    ));
    let mut negative = stated.clone();
    negative.growth[0].acceleration_m_s2 = [-1.0, 0.0, 0.0];
    assert!(verify(&negative, &path, std::slice::from_ref(&fixed)).is_err());
    let mut stray = stated.clone();
    stray.growth[0].obstacle = 3;
    assert!(matches!(
        verify(&stray, &path, std::slice::from_ref(&grown)),
        Err(CertificateError::GrowthOutOfRange {
            index: 0,
            obstacle: 3
        })
    ));
    // certify() states the growth and proves the plan clear of the grown box
    let certificate = crate::certify(&path, std::slice::from_ref(&grown), 8).unwrap();
    assert_eq!(certificate.growth, stated.growth);
    assert_eq!(
        verify(&certificate, &path, std::slice::from_ref(&grown)),
        Ok(())
    );
}

proptest! {
    /// With growth the support still bounds the box at every sampled instant of the interval.
    #[test]
    fn support_bounds_a_growing_box(
        ax in -1.0..1.0f64, w in 0.2..3.0f64,
        nx in -1.0..1.0f64, ny in -1.0..1.0f64, nz in -1.0..1.0f64,
        t0 in 0.0..11.0f64, length in 0.0..3.0f64, v in 0.0..0.5f64, a in 0.0..0.5f64,
    ) {
        let path = fit_path(|t| Vector3::new(2.0 + ax * (w * t).sin(), 0.1 * t, 0.0)).unwrap();
        let obstacle = Obstacle::new(Vector3::new(1.0, 0.8, 0.6), path)
            .with_growth(Growth::uniform(v, a));
        let track = ObstacleTrack::new(&obstacle);
        let n = Vector3::new(nx, ny, nz);
        let support = track.support(&n, t0, t0 + length);
        for k in 0..=200 {
            let t = t0 + length * k as f64 / 200.0;
            let x = n.dot(&obstacle.center_at(t.min(OBSTACLE_PATH_HORIZON_S)))
                + n.abs().dot(&obstacle.half_size_at(t));
            prop_assert!(x <= support + 1e-9, "t {t}: {x} > {support}");
        }
    }
}

fn far_below(obstacle_top_y: f64) -> Certificate {
    Certificate {
        far: vec![FarPlane {
            obstacle: 0,
            normal: [0.0, 1.0, 0.0],
            offset: obstacle_top_y,
        }],
        planes: Vec::new(),
        ..planes_below(0.0)
    }
}

#[test]
fn a_far_plane_proves_the_whole_plan_and_each_fault_is_named() {
    let obstacle = Obstacle::fixed(Vector3::new(1.5, 0.0, 0.0), Vector3::repeat(1.0));
    let obstacles = std::slice::from_ref(&obstacle);
    let path = line(3.0, 0.6);
    assert_eq!(verify(&far_below(0.55), &path, obstacles), Ok(()));
    // the plane cuts the box: the bound does not prove it, nor the exact support
    assert!(matches!(
        verify(&far_below(0.45), &path, obstacles),
        Err(CertificateError::ObstacleCrosses { .. })
    ));
    // a point of the plan on the obstacle's side
    let mut bent = path.clone();
    bent.control_points_mut()[5].y = 0.4;
    assert!(matches!(
        verify(&far_below(0.55), &bent, obstacles),
        Err(CertificateError::TrajectoryCrosses { .. })
    ));
    // a far plane beside segment planes of the same obstacle
    let mut both = far_below(0.55);
    both.planes = planes_below(0.55).planes;
    assert!(matches!(
        verify(&both, &path, obstacles),
        Err(CertificateError::WrongCount { .. })
    ));
    let mut twice = planes_below(0.55);
    twice.planes.pop();
    twice.far = far_below(0.55).far;
    assert!(matches!(
        verify(&twice, &path, obstacles),
        Err(CertificateError::WrongCount { .. } | CertificateError::Duplicate { .. })
    ));
    // an obstacle that does not exist
    let mut stray = far_below(0.55);
    stray.far[0].obstacle = 3;
    assert!(matches!(
        verify(&stray, &path, obstacles),
        Err(CertificateError::OutOfRange { obstacle: 3, .. })
    ));
}

#[test]
fn a_far_plane_of_a_growing_box_is_checked_against_the_assumed_growth() {
    // a box 2 m below the plan whose half sides grow 0.5 m/s: at t_f = 3 s it reaches 1.5 m
    // higher, beyond a plane 1 m above its start
    let grown = Obstacle::fixed(Vector3::new(1.5, -2.0, 0.0), Vector3::repeat(1.0))
        .with_growth(Growth::uniform(0.5, 0.0));
    let path = line(3.0, 0.6);
    let plane_at = |offset: f64| {
        let mut c = far_below(offset);
        c.growth = Certificate::new(Vec::new(), std::slice::from_ref(&grown)).growth;
        c
    };
    assert!(matches!(
        verify(&plane_at(-1.0), &path, std::slice::from_ref(&grown)),
        Err(CertificateError::ObstacleCrosses { .. })
    ));
    assert_eq!(
        verify(&plane_at(0.2), &path, std::slice::from_ref(&grown)),
        Ok(())
    );
    // certify writes the same kind of plane for it
    let certificate = crate::certify(&path, std::slice::from_ref(&grown), 4).unwrap();
    assert_eq!(certificate.far.len(), 1);
    assert!(certificate.planes.is_empty());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    /// Boxes anywhere around a plan: `certify` gives far planes only to boxes the plan cannot
    /// reach, and whatever it returns verifies; a plan through a box is never certified.
    #[test]
    fn certify_with_far_planes_is_sound(
        centres in prop::collection::vec(prop::array::uniform3(-6.0f64..9.0), 1..8),
        y_m in -2.0f64..2.0,
    ) {
        let path = line(3.0, y_m);
        let obstacles: Vec<Obstacle> = centres
            .iter()
            .map(|c| Obstacle::fixed(Vector3::from(*c), Vector3::repeat(1.0)))
            .collect();
        let hits = obstacles.iter().any(|o| {
            (0..=300).any(|k| o.contains(&path.value(3.0 * k as f64 / 300.0), 0.0))
        });
        if let Some(c) = crate::certify(&path, &obstacles, 4) {
            prop_assert!(!hits);
            prop_assert_eq!(verify(&c, &path, &obstacles), Ok(()));
            for plane in &c.far {
                let bound = obstacles[plane.obstacle].bound_until(3.0);
                let plan = cgd_scenario::Aabb::of_points(path.control_points());
                prop_assert!(bound.apart_from(&plan, 0.0));
            }
        }
    }
}
