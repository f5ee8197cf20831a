//! Every Zenoh key expression the gateway uses (listed in TELEMETRY.md), built in one place.
//! The prefix is configurable (default `lab`).

use crate::domain::ExperimentId;

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
}

impl Keys {
    pub fn new(prefix: &str) -> Self {
        Self { prefix: prefix.trim_end_matches('/').to_string() }
    }
    /// Live samples of a rig (JSON frames).
    pub fn telemetry(&self, rig: &str) -> String {
        format!("{}/rigs/{rig}/telemetry", self.prefix)
    }
    /// Rig state changes.
    pub fn status(&self, rig: &str) -> String {
        format!("{}/rigs/{rig}/status", self.prefix)
    }
    /// An experiment's lifecycle events.
    pub fn events(&self, rig: &str, id: ExperimentId) -> String {
        format!("{}/rigs/{rig}/experiments/{id}/events", self.prefix)
    }
    /// Liveliness token while the rig is online.
    pub fn alive(&self, rig: &str) -> String {
        format!("{}/rigs/{rig}/alive", self.prefix)
    }
    /// Every rig's liveliness token (fleet discovery).
    pub fn all_alive(&self) -> String {
        format!("{}/rigs/*/alive", self.prefix)
    }
    /// Every rig's status key.
    pub fn all_status(&self) -> String {
        format!("{}/rigs/*/status", self.prefix)
    }
    /// A rig's descriptor (queryable; `fleet::Descriptor`).
    pub fn info(&self, rig: &str) -> String {
        format!("{}/rigs/{rig}/info", self.prefix)
    }
    /// Requests forwarded to a rig's gateway (queryable; a signed `fleet::envelope`).
    pub fn forward(&self, rig: &str) -> String {
        format!("{}/rigs/{rig}/forward", self.prefix)
    }
    /// The rig a key under `{prefix}/rigs/{rig}/...` is about.
    pub fn rig_of(&self, key: &str) -> Option<String> {
        let rest = key.strip_prefix(&format!("{}/rigs/", self.prefix))?;
        rest.split('/').next().filter(|r| !r.is_empty()).map(str::to_string)
    }
    /// Queryable over stored experiments: `.../experiments/{id}` (the record) and
    /// `.../experiments/{id}/samples` (every sample, JSON).
    pub fn experiments_queryable(&self, rig: &str) -> String {
        format!("{}/rigs/{rig}/experiments/**", self.prefix)
    }
    /// Parses a queried key: (experiment id, wants samples).
    pub fn parse_experiment(&self, rig: &str, key: &str) -> Option<(ExperimentId, bool)> {
        let rest = key.strip_prefix(&format!("{}/rigs/{rig}/experiments/", self.prefix))?;
        let mut parts = rest.split('/');
        let id = ExperimentId::parse(parts.next()?)?;
        match (parts.next(), parts.next()) {
            (None, _) => Some((id, false)),
            (Some("samples"), None) => Some((id, true)),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn keys() {
        let k = super::Keys::new("lab/");
        assert_eq!(k.telemetry("sim"), "lab/rigs/sim/telemetry");
        assert_eq!(k.events("sim", crate::domain::ExperimentId(4)), "lab/rigs/sim/experiments/4/events");
        assert_eq!(
            k.parse_experiment("sim", "lab/rigs/sim/experiments/12"),
            Some((crate::domain::ExperimentId(12), false))
        );
        assert_eq!(
            k.parse_experiment("sim", "lab/rigs/sim/experiments/12/samples"),
            Some((crate::domain::ExperimentId(12), true))
        );
        assert_eq!(k.parse_experiment("sim", "lab/rigs/sim/experiments/12/events"), None);
        assert_eq!(k.parse_experiment("sim", "lab/rigs/other/experiments/12"), None);
        assert_eq!(k.rig_of("lab/rigs/arm2/alive").as_deref(), Some("arm2"));
        assert_eq!(k.rig_of("other/rigs/arm2/alive"), None);
        assert_eq!(k.forward("arm2"), "lab/rigs/arm2/forward");
    }
}
