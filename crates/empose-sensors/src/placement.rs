//! Sensor placement tables (TOML): which vertex carries each sensor and which
//! neighbour fixes the edge e of Eq. 3, per body model, and the `6` / `12` presets.

use std::path::Path;

use serde::Deserialize;

use empose_body::BodyModel;

use crate::SensorError;

const OPEN_TABLE: &str = include_str!("../../../assets/sensors/empose-open.toml");
const SMPL_TABLE: &str = include_str!("../../../assets/sensors/smpl.toml");

/// The paper's 12 sensors in the network's order.
pub const PRESET_12: [&str; 12] = [
    "back",
    "head",
    "right_lower_arm",
    "right_upper_arm",
    "right_shoulder",
    "right_upper_leg",
    "right_lower_leg",
    "left_lower_arm",
    "left_upper_arm",
    "left_shoulder",
    "left_upper_leg",
    "left_lower_leg",
];

/// The paper's 6-sensor subset: back, head, both lower arms, both lower legs.
pub const PRESET_6: [&str; 6] =
    ["back", "head", "right_lower_arm", "right_lower_leg", "left_lower_arm", "left_lower_leg"];

/// One sensor of a placement table.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    /// Sensor name, e.g. "left_lower_arm".
    pub name: String,
    /// Vertex the sensor sits on.
    pub vertex: usize,
    /// Neighbouring vertex fixing the edge e; when absent, the vertex after
    /// `vertex` in the first face (in file order) that uses it.
    pub neighbor: Option<usize>,
}

/// A placement table: the sensors worn, in input order.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Placement {
    /// Body model the vertex ids refer to (checked against the model's id).
    pub model: Option<String>,
    /// Where the EM emitter is worn (a vertex and edge neighbour, like a sensor).
    pub emitter: Option<EmitterSpec>,
    /// The sensors.
    #[serde(rename = "sensor")]
    pub sensors: Vec<SensorSpec>,
}

/// The EM emitter's place on the body.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmitterSpec {
    /// Vertex the emitter sits on.
    pub vertex: usize,
    /// Neighbouring vertex fixing its frame's edge.
    pub neighbor: Option<usize>,
}

impl Placement {
    /// Parses a placement table; `origin` names the source in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, SensorError> {
        toml::from_str(text).map_err(|e| SensorError::Placement { origin: origin.into(), message: e.to_string() })
    }

    /// Reads a placement table from a TOML file.
    pub fn from_file(path: &Path) -> Result<Self, SensorError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| SensorError::Placement { origin: origin.clone(), message: e.to_string() })?;
        Self::parse(&text, &origin)
    }

    /// The full 12-sensor table shipped for a body model id.
    pub fn builtin(model_id: &str) -> Result<Self, SensorError> {
        match model_id {
            empose_body::OPEN_MODEL_ID => Self::parse(OPEN_TABLE, "assets/sensors/empose-open.toml"),
            "smpl" | "smplh" | "smplx" => Self::parse(SMPL_TABLE, "assets/sensors/smpl.toml"),
            other => Err(SensorError::Placement {
                origin: format!("preset for model '{other}'"),
                message: "no built-in placement table for this body model; pass a TOML file".into(),
            }),
        }
    }

    /// A sensor set `6`, `12` (the paper's presets for the model) or a placement TOML file.
    pub fn preset(spec: &str, model: &BodyModel) -> Result<Self, SensorError> {
        let names: &[&str] = match spec {
            "12" => &PRESET_12,
            "6" => &PRESET_6,
            path if Path::new(path).is_file() => return Self::from_file(Path::new(path)),
            other => {
                return Err(SensorError::Placement {
                    origin: format!("sensors '{other}'"),
                    message: "expected 6, 12 or an existing placement TOML file".into(),
                })
            }
        };
        let names: Vec<String> = names.iter().map(|n| n.to_string()).collect();
        Self::builtin(&model.id)?.select(&names)
    }

    /// The sensors `names` of this table, in that order, with its emitter.
    pub fn select(&self, names: &[String]) -> Result<Self, SensorError> {
        let sensors = names
            .iter()
            .map(|n| {
                self.sensors.iter().find(|s| &s.name == n).cloned().ok_or_else(|| SensorError::Placement {
                    origin: format!("the sensor placement for body model '{}'", self.model.as_deref().unwrap_or("?")),
                    message: format!("sensor '{n}' has no placement (it has {:?})", self.names()),
                })
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { model: self.model.clone(), emitter: self.emitter.clone(), sensors })
    }

    /// Sensor names in order.
    pub fn names(&self) -> Vec<String> {
        self.sensors.iter().map(|s| s.name.clone()).collect()
    }
}
