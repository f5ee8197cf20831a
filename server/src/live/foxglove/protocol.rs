//! The Foxglove WebSocket protocol's messages, as far as this gateway speaks it (the spec:
//! github.com/foxglove/ws-protocol, docs/spec.md): JSON `serverInfo`, `status`,
//! `advertise`, `unadvertise` from the server, `subscribe` and `unsubscribe` from the
//! client, and the binary Message Data frame. No capabilities beyond that (no client
//! publishing, parameters, services, assets or server time): a client that asks for one is
//! told so in a `status` error, and the connection stays open.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The subprotocols accepted, in order of preference: the SDK's name, and the older one
/// that Foxglove Studio and most clients send.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];

/// Binary opcode of a Message Data frame (server to client).
pub const OP_MESSAGE_DATA: u8 = 0x01;
/// Bytes before the payload in a Message Data frame: opcode, subscription id, timestamp.
pub const MESSAGE_DATA_HEADER: usize = 1 + 4 + 8;

/// Status levels.
pub const INFO: u8 = 0;
pub const WARNING: u8 = 1;
pub const ERROR: u8 = 2;

/// A channel the server offers.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Channel {
    pub id: u32,
    pub topic: String,
    pub encoding: String,
    pub schema_name: String,
    pub schema: String,
    pub schema_encoding: String,
}

/// A message from the server (JSON text).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "camelCase")]
pub enum ServerMsg {
    #[serde(rename_all = "camelCase")]
    ServerInfo {
        name: String,
        capabilities: Vec<String>,
        supported_encodings: Vec<String>,
        metadata: BTreeMap<String, String>,
        session_id: String,
    },
    Status {
        level: u8,
        message: String,
        /// Lets a client replace an earlier status of the same id.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<String>,
    },
    Advertise {
        channels: Vec<Channel>,
    },
    #[serde(rename_all = "camelCase")]
    Unadvertise {
        channel_ids: Vec<u32>,
    },
}

impl ServerMsg {
    pub fn status(level: u8, message: impl Into<String>, id: Option<String>) -> Self {
        Self::Status { level, message: message.into(), id }
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// One subscription of a `subscribe` message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Subscription {
    /// Chosen by the client; unique among its active subscriptions.
    pub id: u32,
    pub channel_id: u32,
}

/// A message from the client that this server acts on.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "camelCase")]
pub enum ClientMsg {
    Subscribe {
        subscriptions: Vec<Subscription>,
    },
    #[serde(rename_all = "camelCase")]
    Unsubscribe {
        subscription_ids: Vec<u32>,
    },
}

/// Parses a client's text message; the error says what was wrong, for a `status` reply.
pub fn parse_client(text: &str) -> Result<ClientMsg, String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
    let op = v.get("op").and_then(|o| o.as_str()).ok_or("a message needs an \"op\"")?.to_string();
    match op.as_str() {
        "subscribe" | "unsubscribe" => serde_json::from_value(v).map_err(|e| format!("{op}: {e}")),
        other => Err(format!(
            "op {other:?} is not supported: this server offers subscribe and unsubscribe only (no capabilities)"
        )),
    }
}

/// A Message Data frame: opcode 0x01, subscription id (u32 LE), receive timestamp (u64 LE,
/// ns), the payload.
pub fn message_data(subscription: u32, timestamp_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut b = Vec::with_capacity(MESSAGE_DATA_HEADER + payload.len());
    b.push(OP_MESSAGE_DATA);
    b.extend_from_slice(&subscription.to_le_bytes());
    b.extend_from_slice(&timestamp_ns.to_le_bytes());
    b.extend_from_slice(payload);
    b
}

/// The parts of a Message Data frame (for tests and tools): (subscription, timestamp, payload).
pub fn parse_message_data(b: &[u8]) -> Option<(u32, u64, &[u8])> {
    if b.len() < MESSAGE_DATA_HEADER || b[0] != OP_MESSAGE_DATA {
        return None;
    }
    let sub = u32::from_le_bytes(b[1..5].try_into().ok()?);
    let ts = u64::from_le_bytes(b[5..13].try_into().ok()?);
    Some((sub, ts, &b[13..]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn server_messages_round_trip_and_match_the_spec_names() {
        let info = ServerMsg::ServerInfo {
            name: "rig-gateway".into(),
            capabilities: vec![],
            supported_encodings: vec![],
            metadata: BTreeMap::from([("rigs".into(), "sim".into())]),
            session_id: "1".into(),
        };
        let j = info.to_json();
        assert!(j.contains(r#""op":"serverInfo""#) && j.contains(r#""supportedEncodings":[]"#), "{j}");
        assert!(j.contains(r#""sessionId":"1""#), "{j}");
        assert_eq!(serde_json::from_str::<ServerMsg>(&j).unwrap(), info);

        let ch = Channel {
            id: 1,
            topic: "/rigs/sim/samples".into(),
            encoding: "json".into(),
            schema_name: "S".into(),
            schema: "{}".into(),
            schema_encoding: "jsonschema".into(),
        };
        let adv = ServerMsg::Advertise { channels: vec![ch] };
        let j = adv.to_json();
        assert!(j.contains(r#""schemaName":"S""#) && j.contains(r#""schemaEncoding":"jsonschema""#), "{j}");
        assert_eq!(serde_json::from_str::<ServerMsg>(&j).unwrap(), adv);

        let un = ServerMsg::Unadvertise { channel_ids: vec![1, 2] };
        assert_eq!(un.to_json(), r#"{"op":"unadvertise","channelIds":[1,2]}"#);
        let st = ServerMsg::status(WARNING, "slot ends", Some("b4".into()));
        assert_eq!(st.to_json(), r#"{"op":"status","level":1,"message":"slot ends","id":"b4"}"#);
    }

    #[test]
    fn client_messages_parse_per_the_spec_and_others_are_named() {
        let m = parse_client(r#"{"op":"subscribe","subscriptions":[{"id":0,"channelId":3}]}"#).unwrap();
        assert_eq!(m, ClientMsg::Subscribe { subscriptions: vec![Subscription { id: 0, channel_id: 3 }] });
        let m = parse_client(r#"{"op":"unsubscribe","subscriptionIds":[0,1]}"#).unwrap();
        assert_eq!(m, ClientMsg::Unsubscribe { subscription_ids: vec![0, 1] });
        let e = parse_client(r#"{"op":"getParameters","parameterNames":[]}"#).unwrap_err();
        assert!(e.contains("getParameters"), "{e}");
        assert!(parse_client("{").unwrap_err().starts_with("not JSON"));
        assert!(parse_client(r#"{"op":"subscribe"}"#).unwrap_err().contains("subscriptions"));
    }

    #[test]
    fn message_data_round_trips() {
        let b = message_data(7, 1_700_000_000_123_456_789, b"{\"t\":0}");
        assert_eq!(b[0], 1);
        assert_eq!(&b[1..5], &7u32.to_le_bytes());
        assert_eq!(parse_message_data(&b), Some((7, 1_700_000_000_123_456_789, &b"{\"t\":0}"[..])));
        assert_eq!(parse_message_data(&b[..12]), None);
    }
}
