//! JSON Schemas (draft 2020-12) of one sample as a message, for the tools that want a
//! channel's schema with its messages: the Foxglove WebSocket channel of a rig's live
//! samples (`live::foxglove`) and the sample channel of an MCAP export (`export::mcap`).
//! Foxglove and PlotJuggler read the field names and types from them; the fields are those
//! of TELEMETRY.md (live) and of the JSON export (stored), in SI units.

use serde_json::{json, Map, Value};

/// The schema name of a live sample (`/rigs/{rig}/samples` on `/api/v1/foxglove`).
pub const LIVE_SAMPLE: &str = "rig_gateway.LiveSample";
/// The schema name of a stored sample (an MCAP export's `/samples`).
pub const STORED_SAMPLE: &str = "rig_gateway.Sample";
/// The schema name of an event (`/rigs/{rig}/events` and `/rigs/{rig}/status`).
pub const EVENT: &str = "rig_gateway.Event";

const SIGNALS: [(&str, &str); 7] = [
    ("theta_t_ref", "tip angle reference, rad"),
    ("theta_m_ref", "joint angle reference, rad"),
    ("theta_m", "joint (motor) angle, rad"),
    ("theta_t", "tip angle (ground truth; null on a real rig), rad"),
    ("theta_t_est", "tip angle estimated from the strain, rad"),
    ("gamma_c", "coupling torque, N m"),
    ("voltage", "motor voltage, V"),
];

fn nullable(description: &str) -> Value {
    json!({"type": ["number", "null"], "description": description})
}

fn base() -> Map<String, Value> {
    let mut p = Map::new();
    p.insert("t".into(), json!({"type": "number", "description": "time since the experiment started, s"}));
    p.insert("seq".into(), json!({"type": "integer", "minimum": 0, "description": "sample number in the record"}));
    for (name, d) in SIGNALS {
        p.insert(name.into(), nullable(d));
    }
    p.insert(
        "flags".into(),
        json!({"type": "integer", "minimum": 0,
               "description": "1 saturated, 2 overrun, 4 safety override, 8 live gap"}),
    );
    p
}

fn object(title: &str, properties: Map<String, Value>, required: &[&str]) -> String {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": properties,
        "required": required,
    })
    .to_string()
}

/// One live sample: TELEMETRY.md's full-rate sample.
pub fn live_sample() -> String {
    let mut p = base();
    p.insert("tick".into(), json!({"type": "integer", "minimum": 0, "description": "loop period counter of the rig"}));
    p.insert(
        "experiment".into(),
        json!({"type": ["integer", "null"], "description": "experiment whose record holds this sample"}),
    );
    p.insert(
        "phase".into(),
        json!({"type": "string", "enum": ["idle", "arming", "running", "settling", "stopping", "faulted"]}),
    );
    object(LIVE_SAMPLE, p, &["tick", "phase", "t", "seq", "flags"])
}

/// One stored sample, with the digital twin's prediction on a record of a real rig.
pub fn stored_sample() -> String {
    let mut p = base();
    let mut twin = Map::new();
    for (name, d) in SIGNALS.iter().filter(|(n, _)| !n.ends_with("_ref")) {
        twin.insert((*name).into(), nullable(d));
    }
    p.insert(
        "twin".into(),
        json!({"type": "object", "properties": twin,
               "description": "the digital twin's prediction at this tick (records of a real rig)"}),
    );
    object(STORED_SAMPLE, p, &["t", "seq", "flags"])
}

/// One event (TELEMETRY.md's event frame).
pub fn event() -> String {
    let mut p = Map::new();
    p.insert("type".into(), json!({"const": "event"}));
    p.insert("v".into(), json!({"type": "integer"}));
    p.insert("rig".into(), json!({"type": "string"}));
    p.insert("event".into(), json!({"type": "string"}));
    p.insert("experiment".into(), json!({"type": ["integer", "null"]}));
    p.insert("status".into(), json!({"type": ["string", "null"]}));
    p.insert("progress".into(), json!({"type": ["number", "null"]}));
    p.insert("detail".into(), json!({"type": ["object", "null"]}));
    p.insert("at".into(), json!({"type": "string", "format": "date-time"}));
    object(EVENT, p, &["type", "rig", "event", "at"])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every field an exported sample carries is in the stored schema (the live schema is
    /// checked in `live::foxglove`, beside the messages it describes).
    #[test]
    fn the_stored_schema_names_the_fields_an_export_carries() {
        let stored: Value = serde_json::from_str(&stored_sample()).unwrap();
        let s = rt_core::sample::Sample::default();
        let dto = crate::dto::ExportSampleDto { sample: (&s).into(), twin: Some((&s).into()) };
        let msg = serde_json::to_value(dto).unwrap();
        for (k, v) in msg.as_object().unwrap() {
            assert!(stored["properties"].get(k).is_some(), "{k} not in the stored schema");
            if let Some(t) = v.as_object() {
                for k in t.keys() {
                    assert!(stored["properties"]["twin"]["properties"].get(k).is_some(), "twin.{k}");
                }
            }
        }
    }
}
