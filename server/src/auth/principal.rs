//! The caller: a user's name and role, and what the credential it came with may do.

use serde::{Deserialize, Serialize};

/// A user's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Student,
    Instructor,
    Admin,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Student => "student",
            Self::Instructor => "instructor",
            Self::Admin => "admin",
        }
    }
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "student" => Some(Self::Student),
            "instructor" => Some(Self::Instructor),
            "admin" => Some(Self::Admin),
            _ => None,
        }
    }
    /// Instructors and admins see and act on everyone's experiments.
    pub fn staff(self) -> bool {
        self >= Self::Instructor
    }
}

/// What a token may do. A browser session may do what its user's role allows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scope {
    ExperimentsRead,
    ExperimentsWrite,
    RigsControl,
    Admin,
    /// The gateway's operation: `/metrics` and `/api/v1/storage` (staff only).
    OpsRead,
}

/// Every scope, in the order of their names.
pub const ALL_SCOPES: [Scope; 5] =
    [Scope::ExperimentsRead, Scope::ExperimentsWrite, Scope::RigsControl, Scope::Admin, Scope::OpsRead];

impl Scope {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::ExperimentsRead => "experiments:read",
            Self::ExperimentsWrite => "experiments:write",
            Self::RigsControl => "rigs:control",
            Self::Admin => "admin",
            Self::OpsRead => "ops:read",
        }
    }
    pub fn parse(s: &str) -> Option<Self> {
        ALL_SCOPES.into_iter().find(|x| x.as_str() == s)
    }
    fn bit(self) -> u8 {
        1 << (self as u8)
    }
}

/// A set of scopes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Scopes(u8);

impl Scopes {
    pub fn all() -> Self {
        Self(ALL_SCOPES.iter().fold(0, |a, s| a | s.bit()))
    }
    pub fn has(self, s: Scope) -> bool {
        self.0 & s.bit() != 0
    }
    /// Parses `experiments:read,rigs:control`; names the first unknown one.
    pub fn parse(list: &str) -> Result<Self, String> {
        let mut v = 0;
        for part in list.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            v |= Scope::parse(part)
                .ok_or_else(|| {
                    let names: Vec<&str> = ALL_SCOPES.iter().map(|s| s.as_str()).collect();
                    format!("unknown scope {part:?}; the scopes are {}", names.join(", "))
                })?
                .bit();
        }
        Ok(Self(v))
    }
    pub fn names(self) -> Vec<&'static str> {
        ALL_SCOPES.iter().filter(|s| self.has(**s)).map(|s| s.as_str()).collect()
    }
}

/// An authenticated caller.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    pub user_id: i64,
    pub name: String,
    pub role: Role,
    pub scopes: Scopes,
    /// Authenticated by the session cookie (writes then need a same-origin `Origin`).
    pub by_cookie: bool,
    /// The peer address (for the audit log).
    pub from: Option<String>,
}

impl Principal {
    /// Whether the credential allows `s`. The `admin` scope is honoured for admins only.
    pub fn may(&self, s: Scope) -> bool {
        self.scopes.has(s) && (s != Scope::Admin || self.role == Role::Admin)
    }
    /// Whether this caller may see and act on a record owned by `owner`.
    pub fn owns_or_staff(&self, owner: &str) -> bool {
        self.role.staff() || self.name == owner
    }
    /// The one visibility rule of a record, for every face of the gateway (HTTP, the live
    /// streams, Zenoh): its owner and staff see it, and so do the users it is shared with
    /// (`shared_with_caller`: whether this caller is one of them).
    pub fn sees(&self, owner: &str, shared_with_caller: bool) -> bool {
        self.owns_or_staff(owner) || shared_with_caller
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scopes_parse_by_name_and_say_what_is_unknown() {
        let s = Scopes::parse("experiments:read, rigs:control").unwrap();
        assert!(s.has(Scope::ExperimentsRead) && s.has(Scope::RigsControl) && !s.has(Scope::Admin));
        assert_eq!(s.names(), ["experiments:read", "rigs:control"]);
        assert!(Scopes::parse("experiments:raed").unwrap_err().contains("experiments:raed"));
        assert_eq!(Scopes::all().names().len(), 5);
        let p = Principal {
            user_id: 1,
            name: "ada".into(),
            role: Role::Student,
            scopes: Scopes::all(),
            by_cookie: false,
            from: None,
        };
        assert!(!p.may(Scope::Admin), "a student's token never acts as admin");
        assert!(p.owns_or_staff("ada") && !p.owns_or_staff("bob"));
    }
}
