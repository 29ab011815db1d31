//! Foxglove 3D scenes as JSON `foxglove.SceneUpdate` messages (message encoding `json`, schema
//! encoding `jsonschema`), and the MCAP of one plan: topic `/scene` (one update every 0.1 s of
//! the plan: the obstacle where it is at that time, every trajectory, the UAV on the chosen one),
//! topic `/plan` (the plan JSON once) and a `cgd.plan` metadata record. One file, over 600
//! lines with its tests: every scene (a plan's, a data set's, a flight's) is built from the same
//! entity helpers and schema.
//!
//! Every entity is drawn in the frame `agent` (docs/problem.md#agent-frame: the UAV at the origin, yaw 0, at
//! planning time). Each update first deletes every earlier entity, so that scenes with fewer
//! trajectories never show stale ones.

use std::collections::BTreeMap;
use std::path::Path;

use cgd_metrics::PlanJson;
use cgd_scenario::{Scenario, OBSTACLE_PATH_HORIZON_S};
use cgd_trajectory::Trajectory;
use nalgebra::Vector3;
use serde_json::{json, Value};

use crate::VizError;

/// Schema name Foxglove recognises for 3D scenes (matched exactly).
pub const SCENE_UPDATE_SCHEMA_NAME: &str = "foxglove.SceneUpdate";
/// Schema name of the `/plan` topic of a plan MCAP.
pub const PLAN_SCHEMA_NAME: &str = "cgd.Plan";
/// Frame every entity is expressed in.
pub const FRAME_ID: &str = "agent";
/// Period of the `/scene` updates in a plan MCAP (s).
pub const SCENE_PERIOD_S: f64 = 0.1;
/// Sampling period of the drawn trajectory line strips (s).
pub const LINE_SAMPLE_PERIOD_S: f64 = 0.05;
/// Diameter of the goal and UAV spheres (m).
pub const GOAL_SPHERE_DIAMETER_M: f64 = 0.2;
pub const UAV_SPHERE_DIAMETER_M: f64 = 0.2;
/// `LinePrimitive.type` for a line strip.
pub const LINE_STRIP: u8 = 0;
/// `SceneEntityDeletion.type` deleting every entity.
pub const DELETE_ALL: u8 = 1;

const NANOS_PER_SECOND: f64 = 1e9;

/// The JSON schema (draft 2020-12) of the `foxglove.SceneUpdate` fields this crate writes: a
/// subset of Foxglove's published schema with the same names and meanings.
/// Adds the `foxglove.SceneUpdate` JSON schema to an MCAP writer (every scene this project
/// writes uses it) and returns its id, for the caller's `/scene` channel.
pub fn add_scene_update_schema<W: std::io::Write + std::io::Seek>(
    writer: &mut mcap::Writer<W>,
) -> Result<u16, mcap::McapError> {
    writer.add_schema(
        SCENE_UPDATE_SCHEMA_NAME,
        "jsonschema",
        scene_update_schema().to_string().as_bytes(),
    )
}

pub fn scene_update_schema() -> Value {
    let number = json!({"type": "number"});
    let time = json!({
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}
        }
    });
    let duration = json!({
        "type": "object",
        "title": "duration",
        "properties": {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}
        }
    });
    let vector3 = json!({
        "type": "object",
        "title": "foxglove.Vector3",
        "properties": {"x": number, "y": number, "z": number}
    });
    let quaternion = json!({
        "type": "object",
        "title": "foxglove.Quaternion",
        "properties": {"x": number, "y": number, "z": number, "w": number}
    });
    let pose = json!({
        "type": "object",
        "title": "foxglove.Pose",
        "properties": {"position": vector3, "orientation": quaternion}
    });
    let color = json!({
        "type": "object",
        "title": "foxglove.Color",
        "properties": {"r": number, "g": number, "b": number, "a": number}
    });
    let point3 = json!({
        "type": "object",
        "title": "foxglove.Point3",
        "properties": {"x": number, "y": number, "z": number}
    });
    let sized_primitive = |title: &str| {
        json!({
            "type": "object",
            "title": title,
            "properties": {"pose": pose, "size": vector3, "color": color}
        })
    };
    let line = json!({
        "type": "object",
        "title": "foxglove.LinePrimitive",
        "properties": {
            "type": {"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST",
                     "oneOf": [{"title": "LINE_STRIP", "const": 0},
                               {"title": "LINE_LOOP", "const": 1},
                               {"title": "LINE_LIST", "const": 2}]},
            "pose": pose,
            "thickness": number,
            "scale_invariant": {"type": "boolean"},
            "points": {"type": "array", "items": point3},
            "color": color,
            "colors": {"type": "array", "items": color},
            "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}}
        }
    });
    let key_value = json!({
        "type": "object",
        "title": "foxglove.KeyValuePair",
        "properties": {"key": {"type": "string"}, "value": {"type": "string"}}
    });
    let empty_array = json!({"type": "array", "items": {"type": "object"}});
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCENE_UPDATE_SCHEMA_NAME,
        "description": "An update to the entities displayed in a 3D scene",
        "type": "object",
        "properties": {
            "deletions": {
                "type": "array",
                "items": {
                    "type": "object",
                    "title": "foxglove.SceneEntityDeletion",
                    "properties": {
                        "timestamp": time,
                        "type": {"type": "integer", "description": "0 MATCHING_ID, 1 ALL",
                                 "oneOf": [{"title": "MATCHING_ID", "const": 0},
                                           {"title": "ALL", "const": 1}]},
                        "id": {"type": "string"}
                    }
                }
            },
            "entities": {
                "type": "array",
                "items": {
                    "type": "object",
                    "title": "foxglove.SceneEntity",
                    "properties": {
                        "timestamp": time,
                        "frame_id": {"type": "string"},
                        "id": {"type": "string"},
                        "lifetime": duration,
                        "frame_locked": {"type": "boolean"},
                        "metadata": {"type": "array", "items": key_value},
                        "arrows": empty_array,
                        "cubes": {"type": "array", "items": sized_primitive("foxglove.CubePrimitive")},
                        "spheres": {"type": "array", "items": sized_primitive("foxglove.SpherePrimitive")},
                        "cylinders": empty_array,
                        "lines": {"type": "array", "items": line},
                        "triangles": empty_array,
                        "texts": empty_array,
                        "models": empty_array
                    }
                }
            }
        }
    })
}

/// `{sec, nsec}` of a non-negative time in seconds (negative or non-finite times give 0).
pub fn time_json(time_s: f64) -> Value {
    let nanos = if time_s.is_finite() && time_s > 0.0 {
        (time_s * NANOS_PER_SECOND).round() as u64
    } else {
        0
    };
    json!({"sec": nanos / 1_000_000_000, "nsec": nanos % 1_000_000_000})
}

fn vector_json(v: &Vector3<f64>) -> Value {
    json!({"x": v.x, "y": v.y, "z": v.z})
}

fn pose_json(position: &Vector3<f64>) -> Value {
    json!({
        "position": vector_json(position),
        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    })
}

fn color_json(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({"r": r, "g": g, "b": b, "a": a})
}

fn line_strip(points: &[Vector3<f64>], thickness_m: f64, color: Value) -> Value {
    json!({
        "type": LINE_STRIP,
        "pose": pose_json(&Vector3::zeros()),
        "thickness": thickness_m,
        "scale_invariant": false,
        "points": points.iter().map(vector_json).collect::<Vec<_>>(),
        "color": color,
        "colors": [],
        "indices": []
    })
}

fn entity(
    stamp: &Value,
    id: &str,
    metadata: &[(&str, String)],
    cubes: Vec<Value>,
    spheres: Vec<Value>,
    lines: Vec<Value>,
) -> Value {
    json!({
        "timestamp": stamp,
        "frame_id": FRAME_ID,
        "id": id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": false,
        "metadata": metadata
            .iter()
            .map(|(k, v)| json!({"key": k, "value": v}))
            .collect::<Vec<_>>(),
        "arrows": [],
        "cubes": cubes,
        "spheres": spheres,
        "cylinders": [],
        "lines": lines,
        "triangles": [],
        "texts": [],
        "models": []
    })
}

/// Positions of `trajectory` every [`LINE_SAMPLE_PERIOD_S`], end point included.
fn sampled_positions(trajectory: &Trajectory) -> Vec<Vector3<f64>> {
    let t_final_s = trajectory.t_final_s();
    let steps = (t_final_s / LINE_SAMPLE_PERIOD_S).ceil().max(1.0) as usize;
    (0..=steps)
        .map(|k| {
            trajectory
                .position
                .value((k as f64 * LINE_SAMPLE_PERIOD_S).min(t_final_s))
        })
        .collect()
}

/// The scene of one query at `time_s` after planning time, stamped `time_s`: see
/// [`scene_update_at`].
pub fn scene_update(
    scenario: &Scenario,
    trajectories: &[Trajectory],
    highlight: Option<usize>,
    time_s: f64,
) -> Value {
    scene_update_at(scenario, trajectories, highlight, time_s, time_s)
}

/// The scene of one query: the obstacle's inflated box where it is `plan_time_s` after
/// planning time and its centre path over the whole horizon, the goal, every trajectory (the
/// highlighted one thick and orange, the others thin and grey-blue) and the UAV on the
/// highlighted trajectory (else the first) at `plan_time_s` (held at its end). Entities are
/// stamped `stamp_s` (the message's log time, in seconds).
pub fn scene_update_at(
    scenario: &Scenario,
    trajectories: &[Trajectory],
    highlight: Option<usize>,
    plan_time_s: f64,
    stamp_s: f64,
) -> Value {
    let stamp = time_json(stamp_s);
    let path_steps = 100usize;
    let mut entities = Vec::with_capacity(scenario.obstacles.len() + 2 + trajectories.len());
    for (index, obstacle) in scenario.obstacles.iter().enumerate() {
        let center = obstacle.center_at(plan_time_s);
        let obstacle_path: Vec<Vector3<f64>> = (0..=path_steps)
            .map(|k| obstacle.center_at(k as f64 * OBSTACLE_PATH_HORIZON_S / path_steps as f64))
            .collect();
        // the first keeps the id "obstacle" that older layouts refer to
        let id = if index == 0 {
            "obstacle".to_string()
        } else {
            format!("obstacle-{index}")
        };
        entities.push(entity(
            &stamp,
            &id,
            &[("plan_time_s", format!("{plan_time_s:.3}"))],
            vec![json!({
                "pose": pose_json(&center),
                "size": vector_json(&obstacle.inflated_size),
                "color": color_json(0.85, 0.2, 0.2, 0.45)
            })],
            vec![],
            vec![line_strip(
                &obstacle_path,
                0.02,
                color_json(0.85, 0.2, 0.2, 0.8),
            )],
        ));
    }
    entities.extend([entity(
        &stamp,
        "goal",
        &[],
        vec![],
        vec![json!({
            "pose": pose_json(&scenario.goal),
            "size": vector_json(&Vector3::repeat(GOAL_SPHERE_DIAMETER_M)),
            "color": color_json(0.1, 0.7, 0.2, 0.9)
        })],
        vec![],
    )]);
    for (i, trajectory) in trajectories.iter().enumerate() {
        let chosen = highlight == Some(i);
        let (thickness_m, color) = if chosen {
            (0.05, color_json(1.0, 0.55, 0.0, 1.0))
        } else {
            (0.015, color_json(0.45, 0.5, 0.65, 0.7))
        };
        entities.push(entity(
            &stamp,
            &format!("trajectory-{i}"),
            &[
                ("t_final_s", format!("{:.3}", trajectory.t_final_s())),
                ("highlighted", chosen.to_string()),
            ],
            vec![],
            vec![],
            vec![line_strip(
                &sampled_positions(trajectory),
                thickness_m,
                color,
            )],
        ));
    }
    let followed = highlight
        .and_then(|i| trajectories.get(i))
        .or_else(|| trajectories.first());
    if let Some(trajectory) = followed {
        let t_s = plan_time_s.clamp(0.0, trajectory.t_final_s());
        entities.push(entity(
            &stamp,
            "uav",
            &[],
            vec![],
            vec![json!({
                "pose": pose_json(&trajectory.position.value(t_s)),
                "size": vector_json(&Vector3::repeat(UAV_SPHERE_DIAMETER_M)),
                "color": color_json(0.1, 0.3, 0.9, 1.0)
            })],
            vec![],
        ));
    }
    json!({
        "deletions": [{"timestamp": stamp, "type": DELETE_ALL, "id": ""}],
        "entities": entities
    })
}

/// A loose JSON schema of the plan file (docs/formats.md#plan) for the `/plan` topic.
pub fn plan_schema() -> Value {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": PLAN_SCHEMA_NAME,
        "description": "A plan file of cgd (docs/formats.md#plan): scenario, chosen trajectory, metrics",
        "type": "object",
        "properties": {
            "scenario": {"type": "object"},
            "trajectory": {"type": "object"},
            "metrics": {"type": "object"}
        },
        "required": ["scenario", "trajectory", "metrics"]
    })
}

fn mcap_error(path: &Path) -> impl Fn(mcap::McapError) -> VizError + '_ {
    move |e| VizError::Mcap {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Writes the MCAP of one plan (zstd): `/scene` every [`SCENE_PERIOD_S`] over the plan's
/// duration (its `trajectory.t_final`, end included), `/plan` once, and `cgd.plan` metadata.
/// `trajectories` are every rollout (the plan's own trajectory when empty); `highlight` the
/// chosen one's index. Written to a temporary file beside `path`, then renamed.
pub fn write_plan_mcap(
    path: &Path,
    plan: &PlanJson,
    trajectories: &[Trajectory],
    highlight: Option<usize>,
) -> Result<(), VizError> {
    let source = path.display().to_string();
    let scenario = plan
        .scenario
        .to_scenario(&source)
        .map_err(|e| VizError::Plan(e.to_string()))?;
    let plan_trajectory = plan
        .trajectory
        .to_trajectory(&source)
        .map_err(|e| VizError::Plan(e.to_string()))?;
    let (trajectories, highlight): (Vec<Trajectory>, Option<usize>) = if trajectories.is_empty() {
        (vec![plan_trajectory.clone()], Some(0))
    } else {
        (trajectories.to_vec(), highlight)
    };
    let duration_s = plan_trajectory.t_final_s();
    let plan_bytes = serde_json::to_vec(plan).map_err(|e| VizError::Plan(e.to_string()))?;

    let bytes = {
        let err = mcap_error(path);
        let mut buffer = std::io::Cursor::new(Vec::new());
        let mut writer = mcap::Writer::with_options(
            &mut buffer,
            mcap::WriteOptions::new()
                .compression(Some(mcap::Compression::Zstd))
                .compression_threads(0)
                .profile(""),
        )
        .map_err(&err)?;
        let scene_schema = add_scene_update_schema(&mut writer).map_err(&err)?;
        let plan_schema_id = writer
            .add_schema(
                PLAN_SCHEMA_NAME,
                "jsonschema",
                plan_schema().to_string().as_bytes(),
            )
            .map_err(&err)?;
        let scene_channel = writer
            .add_channel(scene_schema, "/scene", "json", &BTreeMap::new())
            .map_err(&err)?;
        let plan_channel = writer
            .add_channel(plan_schema_id, "/plan", "json", &BTreeMap::new())
            .map_err(&err)?;
        writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: plan_channel,
                    sequence: 0,
                    log_time: 0,
                    publish_time: 0,
                },
                &plan_bytes,
            )
            .map_err(&err)?;
        let frames = scene_frame_times(duration_s);
        for (k, &time_s) in frames.iter().enumerate() {
            let update = scene_update(&scenario, &trajectories, highlight, time_s);
            let nanos = (time_s * NANOS_PER_SECOND).round() as u64;
            writer
                .write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: scene_channel,
                        sequence: k as u32,
                        log_time: nanos,
                        publish_time: nanos,
                    },
                    update.to_string().as_bytes(),
                )
                .map_err(&err)?;
        }
        let mut metadata = BTreeMap::new();
        metadata.insert("t_final_s".to_string(), format!("{duration_s}"));
        metadata.insert("trajectories".to_string(), trajectories.len().to_string());
        metadata.insert(
            "highlight".to_string(),
            highlight.map(|h| h.to_string()).unwrap_or_default(),
        );
        metadata.insert("scene_updates".to_string(), frames.len().to_string());
        metadata.insert(
            "crate_version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        );
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "cgd.plan".to_string(),
                metadata,
            })
            .map_err(&err)?;
        writer.finish().map_err(&err)?;
        drop(writer);
        buffer.into_inner()
    };
    cgd_scenario::file::write_atomically(path, &bytes).map_err(|e| VizError::Io {
        path: source,
        source: e,
    })
}

/// Times of the `/scene` updates over `[0, duration_s]`: every [`SCENE_PERIOD_S`], the end
/// included.
pub fn scene_frame_times(duration_s: f64) -> Vec<f64> {
    let duration_s = if duration_s.is_finite() {
        duration_s.max(0.0)
    } else {
        0.0
    };
    let steps = (duration_s / SCENE_PERIOD_S - 1e-9).ceil().max(0.0) as usize;
    (0..=steps)
        .map(|k| (k as f64 * SCENE_PERIOD_S).min(duration_s))
        .collect()
}

#[cfg(test)]
mod tests;
