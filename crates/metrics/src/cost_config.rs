//! The cost's settings (`[cost]`, docs/cost.md#cost): the paper's weights, the camera cone and
//! the FOV term's sample period, defaults and valid ranges in one place. Every field is
//! checked as it is read (a NaN, a negative or an absurd value is refused, naming the field),
//! and [`CostConfig::validate`] checks a config built in code the same way. They change what a
//! planner optimises and what a plan's cost is, never a verdict: the violation tolerances,
//! the violation check's sample period and the goal tolerance are fixed ([`crate::verdict`]).

use serde::{Deserialize, Deserializer, Serialize};

/// Largest weight a config may give any cost term.
pub const MAX_COST_WEIGHT: f64 = 1e6;

/// Shortest and longest sample period of the FOV term (s).
pub const SAMPLE_PERIOD_RANGE_S: (f64, f64) = (1e-4, 1.0);

/// A cost setting outside its valid range.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("field `{field}`: {reason}")]
pub struct CostConfigError {
    /// The field, without the table's name (`time_weight`).
    pub field: &'static str,
    pub reason: String,
}

/// The paper's cost weights, the camera cone and the FOV term's sample period, defaults in
/// one place (docs/cost.md#cost).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CostConfig {
    /// α_j, in [0, 1e6].
    #[serde(deserialize_with = "jerk_weight")]
    pub jerk_weight: f64,
    /// α_ψ, in [0, 1e6].
    #[serde(deserialize_with = "yaw_acceleration_weight")]
    pub yaw_acceleration_weight: f64,
    /// α_T (per s), in [0, 1e6].
    #[serde(deserialize_with = "time_weight")]
    pub time_weight: f64,
    /// α_gp (per m²), in [0, 1e6].
    #[serde(deserialize_with = "goal_weight")]
    pub goal_weight: f64,
    /// α_FOV, in [0, 1e6].
    #[serde(deserialize_with = "fov_weight")]
    pub fov_weight: f64,
    /// Half-angle of the camera cone (degrees), in (0, 180).
    #[serde(deserialize_with = "fov_half_angle_deg")]
    pub fov_half_angle_deg: f64,
    /// Sampling period of the FOV term (s), in [1e-4, 1]. Collision is never sampled, and the
    /// dense violation check always samples every `verdict::DENSE_SAMPLE_PERIOD_S` = 10 ms.
    #[serde(deserialize_with = "sample_period_s")]
    pub sample_period_s: f64,
}

impl Default for CostConfig {
    fn default() -> Self {
        Self {
            jerk_weight: 1e-6,
            yaw_acceleration_weight: 1e-6,
            time_weight: 8.0,
            goal_weight: 1e3,
            fov_weight: 1e2,
            fov_half_angle_deg: 38.0,
            sample_period_s: 0.01,
        }
    }
}

/// Why `value` is outside `field`'s range, if it is.
fn out_of_range(field: &str, value: f64) -> Option<String> {
    let (ok, range) = match field {
        "fov_half_angle_deg" => (value > 0.0 && value < 180.0, "(0, 180) degrees".to_string()),
        "sample_period_s" => {
            let (lo, hi) = SAMPLE_PERIOD_RANGE_S;
            (value >= lo && value <= hi, format!("[{lo}, {hi}] s"))
        }
        _ => (
            (0.0..=MAX_COST_WEIGHT).contains(&value),
            format!("[0, {MAX_COST_WEIGHT:e}]"),
        ),
    };
    (!ok).then(|| format!("must be in {range}, got {value}"))
}

impl CostConfig {
    /// Every field with its name, in the file's order.
    fn fields(&self) -> [(&'static str, f64); 7] {
        [
            ("jerk_weight", self.jerk_weight),
            ("yaw_acceleration_weight", self.yaw_acceleration_weight),
            ("time_weight", self.time_weight),
            ("goal_weight", self.goal_weight),
            ("fov_weight", self.fov_weight),
            ("fov_half_angle_deg", self.fov_half_angle_deg),
            ("sample_period_s", self.sample_period_s),
        ]
    }

    /// Refuses the first field outside its range (what reading a file refuses too).
    pub fn validate(&self) -> Result<(), CostConfigError> {
        for (field, value) in self.fields() {
            if let Some(reason) = out_of_range(field, value) {
                return Err(CostConfigError { field, reason });
            }
        }
        Ok(())
    }
}

/// Reads one number and refuses it outside `field`'s range (the error names the field through
/// the reader's path: `cost.time_weight`).
fn checked<'de, D: Deserializer<'de>>(deserializer: D, field: &str) -> Result<f64, D::Error> {
    let value = f64::deserialize(deserializer)?;
    match out_of_range(field, value) {
        Some(reason) => Err(serde::de::Error::custom(reason)),
        None => Ok(value),
    }
}

macro_rules! checked_fields {
    ($($name:ident),*) => {$(
        fn $name<'de, D: Deserializer<'de>>(deserializer: D) -> Result<f64, D::Error> {
            checked(deserializer, stringify!($name))
        }
    )*};
}

checked_fields!(
    jerk_weight,
    yaw_acceleration_weight,
    time_weight,
    goal_weight,
    fov_weight,
    fov_half_angle_deg,
    sample_period_s
);

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn defaults_are_valid_and_tolerances_are_not_settings() {
        assert_eq!(CostConfig::default().validate(), Ok(()));
        let e = cgd_io::parse_toml::<CostConfig>("dense_tolerance = 1e9\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("c.toml: ") && e.contains("dense_tolerance"),
            "{e}"
        );
        let e = cgd_io::parse_toml::<CostConfig>("time_weight = nan\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("c.toml: field `time_weight`: "), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
    }

    fn hostile() -> impl Strategy<Value = f64> {
        prop_oneof![
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            Just(-0.5),
            Just(1e9),
            Just(1e308),
            Just(-1e-300),
            -1e12f64..-1e-12,
            1e6f64 * (1.0 + 1e-9)..1e300,
        ]
    }

    proptest! {
        /// Any field set to a NaN, an infinity, a negative or an absurd value is refused when
        /// a TOML file is read (one line naming the file and the field) and by `validate`;
        /// the same field at a value inside its range is accepted.
        #[test]
        fn extreme_values_are_refused_at_load(field in 0usize..7, value in hostile(), fine in 0.01f64..0.5) {
            let name = CostConfig::default().fields()[field].0;
            let literal = if value.is_nan() {
                "nan".to_string()
            } else if value.is_infinite() {
                if value > 0.0 { "inf".into() } else { "-inf".into() }
            } else {
                format!("{:e}", value)
            };
            let e = cgd_io::parse_toml::<CostConfig>(&format!("{} = {}\n", name, literal), "c.toml")
                .unwrap_err()
                .to_string();
            let prefix = format!("c.toml: field `{}`: must be in ", name);
            prop_assert!(e.starts_with(&prefix), "{}", e);
            prop_assert_eq!(e.lines().count(), 1);
            let mut built = CostConfig::default();
            let fields = [
                &mut built.jerk_weight, &mut built.yaw_acceleration_weight,
                &mut built.time_weight, &mut built.goal_weight, &mut built.fov_weight,
                &mut built.fov_half_angle_deg, &mut built.sample_period_s,
            ];
            *fields[field] = value;
            prop_assert_eq!(built.validate().map_err(|e| e.field), Err(name));
            let ok = cgd_io::parse_toml::<CostConfig>(&format!("{} = {}\n", name, fine), "c.toml");
            prop_assert!(ok.is_ok(), "{:?}", ok);
        }
    }
}
