//! The fabric's parameters: one JSON file (the bundled robot's:
//! `python/ngf_rt/data/fabric_kuka_allegro.json`, every number explained in docs/fabric.md).
//!
//! Every key is required and unknown keys are refused (a typo must not silently fall back
//! to a default); keys starting with `_` are comments. [`FabricConfig::from_json_with`] lays
//! a partial document over a complete one (objects merge key by key, anything else replaces).

use serde_json::{json, Map, Value};

use super::attractor::AttractorParams;
use super::barrier::BarrierParams;
use super::collision::CollisionParams;
use super::energy::{DampingParams, EnergyParams};
use super::orientation::OrientationParams;
use super::posture::PostureParams;
use super::speed::SpeedLimitParams;

/// Why a fabric configuration was refused (the message names the key).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("fabric config: {0}")]
pub struct FabricConfigError(pub String);

fn err<T>(msg: impl Into<String>) -> Result<T, FabricConfigError> {
    Err(FabricConfigError(msg.into()))
}

/// The whole fabric configuration (see docs/fabric.md for what each term does).
#[derive(Debug, Clone, PartialEq)]
pub struct FabricConfig {
    /// The frame whose pose the palm targets are for.
    pub palm_frame: String,
    /// The hand joints (the finger-target term's; every other joint is postured).
    pub hand_joints: Vec<String>,
    /// Default configuration (n values, joint order): the posture target of the non-hand
    /// joints and the hand target when none is given.
    pub default_config: Vec<f64>,
    /// Default rollout step and the controller's policy step, s.
    pub dt: f64,
    /// Metric added on every joint (keeps the combined metric positive definite).
    pub base_metric: f64,
    /// Palm position attractor.
    pub position: AttractorParams,
    /// Palm orientation attractor.
    pub orientation: OrientationParams,
    /// Joint-limit barriers.
    pub limits: BarrierParams,
    /// Joint speed limits.
    pub speed_limits: SpeedLimitParams,
    /// Posture (redundancy resolution).
    pub posture: PostureParams,
    /// Finger joint targets.
    pub fingers: AttractorParams,
    /// Table and self-collision avoidance.
    pub collision: CollisionParams,
    /// Damping.
    pub damping: DampingParams,
    /// Speed control (execution energy).
    pub energy: EnergyParams,
}

/// The bundled robot's configuration file's text.
pub const KUKA_ALLEGRO_JSON: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../python/ngf_rt/data/fabric_kuka_allegro.json"
));

struct Obj<'a> {
    path: String,
    map: &'a Map<String, Value>,
}

impl<'a> Obj<'a> {
    fn new(v: &'a Value, path: &str, keys: &[&str]) -> Result<Self, FabricConfigError> {
        let Some(map) = v.as_object() else {
            return err(format!("{} must be an object", name(path)));
        };
        for k in map.keys() {
            if !k.starts_with('_') && !keys.contains(&k.as_str()) {
                return err(format!(
                    "unknown key {:?} in {} (expected: {})",
                    join(path, k),
                    name(path),
                    keys.join(", ")
                ));
            }
        }
        for k in keys {
            if !map.contains_key(*k) {
                return err(format!("{:?} is missing", join(path, k)));
            }
        }
        Ok(Obj {
            path: path.to_string(),
            map,
        })
    }

    fn key(&self, k: &str) -> String {
        join(&self.path, k)
    }

    fn num(&self, k: &str) -> Result<f64, FabricConfigError> {
        match self.map[k].as_f64() {
            Some(v) if v.is_finite() => Ok(v),
            _ => err(format!(
                "{:?} must be a finite number, got {}",
                self.key(k),
                self.map[k]
            )),
        }
    }

    fn pos(&self, k: &str) -> Result<f64, FabricConfigError> {
        let v = self.num(k)?;
        if v > 0.0 {
            Ok(v)
        } else {
            err(format!("{:?} must be > 0, got {v}", self.key(k)))
        }
    }

    fn nonneg(&self, k: &str) -> Result<f64, FabricConfigError> {
        let v = self.num(k)?;
        if v >= 0.0 {
            Ok(v)
        } else {
            err(format!("{:?} must be >= 0, got {v}", self.key(k)))
        }
    }

    fn fraction(&self, k: &str) -> Result<f64, FabricConfigError> {
        let v = self.num(k)?;
        if v > 0.0 && v < 1.0 {
            Ok(v)
        } else {
            err(format!("{:?} must be in (0, 1), got {v}", self.key(k)))
        }
    }

    fn flag(&self, k: &str) -> Result<bool, FabricConfigError> {
        self.map[k].as_bool().map_or_else(
            || err(format!("{:?} must be true or false", self.key(k))),
            Ok,
        )
    }

    fn string(&self, k: &str) -> Result<String, FabricConfigError> {
        self.map[k].as_str().map_or_else(
            || err(format!("{:?} must be a string", self.key(k))),
            |s| Ok(s.to_string()),
        )
    }

    fn strings(&self, k: &str) -> Result<Vec<String>, FabricConfigError> {
        let bad = || err(format!("{:?} must be a list of strings", self.key(k)));
        let Some(a) = self.map[k].as_array() else {
            return bad();
        };
        a.iter()
            .map(|v| v.as_str().map(str::to_string))
            .collect::<Option<Vec<_>>>()
            .map_or_else(bad, Ok)
    }

    fn nums(&self, k: &str) -> Result<Vec<f64>, FabricConfigError> {
        let bad = || {
            err(format!(
                "{:?} must be a list of finite numbers",
                self.key(k)
            ))
        };
        let Some(a) = self.map[k].as_array() else {
            return bad();
        };
        a.iter()
            .map(|v| v.as_f64().filter(|x| x.is_finite()))
            .collect::<Option<Vec<_>>>()
            .map_or_else(bad, Ok)
    }

    fn sub(&self, k: &str, keys: &[&str]) -> Result<Obj<'a>, FabricConfigError> {
        Obj::new(&self.map[k], &self.key(k), keys)
    }
}

fn join(path: &str, k: &str) -> String {
    if path.is_empty() {
        k.to_string()
    } else {
        format!("{path}.{k}")
    }
}

fn name(path: &str) -> String {
    if path.is_empty() {
        "the config".to_string()
    } else {
        format!("{path:?}")
    }
}

const ATTRACTOR: [&str; 7] = [
    "enabled",
    "gain",
    "sharpness",
    "metric_far",
    "metric_near",
    "metric_radius",
    "damping",
];
const BARRIER: [&str; 8] = [
    "enabled",
    "engage",
    "metric",
    "repulsion",
    "bending",
    "braking",
    "damping",
    "floor",
];

fn attractor_params(s: &Obj<'_>) -> Result<AttractorParams, FabricConfigError> {
    Ok(AttractorParams {
        enabled: s.flag("enabled")?,
        gain: s.nonneg("gain")?,
        sharpness: s.pos("sharpness")?,
        metric_far: s.nonneg("metric_far")?,
        metric_near: s.nonneg("metric_near")?,
        metric_radius: s.pos("metric_radius")?,
        damping: s.nonneg("damping")?,
    })
}

fn barrier_params(s: &Obj<'_>) -> Result<BarrierParams, FabricConfigError> {
    let b = BarrierParams {
        enabled: s.flag("enabled")?,
        engage: s.pos("engage")?,
        metric: s.nonneg("metric")?,
        repulsion: s.nonneg("repulsion")?,
        bending: s.nonneg("bending")?,
        braking: s.nonneg("braking")?,
        damping: s.nonneg("damping")?,
        floor: s.pos("floor")?,
    };
    if b.floor >= b.engage {
        return err(format!(
            "{:?} ({}) must be below {:?} ({})",
            s.key("floor"),
            b.floor,
            s.key("engage"),
            b.engage
        ));
    }
    Ok(b)
}

/// Objects merge key by key; anything else in `over` replaces.
fn merge(base: &mut Value, over: Value) {
    match (base, over) {
        (Value::Object(b), Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

fn parse(text: &str, what: &str) -> Result<Value, FabricConfigError> {
    serde_json::from_str(text).map_or_else(|e| err(format!("{what} is not valid JSON: {e}")), Ok)
}

impl FabricConfig {
    /// The bundled robot's configuration.
    pub fn kuka_allegro() -> Self {
        Self::from_json(KUKA_ALLEGRO_JSON).expect("the bundled fabric config is valid")
    }

    /// Parses a complete configuration.
    pub fn from_json(text: &str) -> Result<Self, FabricConfigError> {
        Self::from_value(&parse(text, "the config")?)
    }

    /// `overrides` (a partial document) laid over the complete `base`.
    pub fn from_json_with(base: &str, overrides: &str) -> Result<Self, FabricConfigError> {
        let mut v = parse(base, "the base config")?;
        merge(&mut v, parse(overrides, "the overrides")?);
        Self::from_value(&v)
    }

    /// Reads a complete configuration file.
    pub fn from_file(path: impl AsRef<std::path::Path>) -> Result<Self, FabricConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|e| FabricConfigError(format!("cannot read {}: {e}", path.display())))?;
        Self::from_json(&text)
    }

    fn from_value(v: &Value) -> Result<Self, FabricConfigError> {
        let top = Obj::new(
            v,
            "",
            &[
                "palm_frame",
                "hand_joints",
                "default_config",
                "dt",
                "base_metric",
                "position",
                "orientation",
                "limits",
                "speed_limits",
                "posture",
                "fingers",
                "table",
                "self_collision",
                "damping",
                "energy",
            ],
        )?;
        let orientation = {
            let mut keys = ATTRACTOR.to_vec();
            keys.push("length");
            let s = top.sub("orientation", &keys)?;
            OrientationParams {
                attractor: attractor_params(&s)?,
                length: s.pos("length")?,
            }
        };
        let speed = top.sub(
            "speed_limits",
            &["enabled", "engage", "metric", "deceleration", "floor"],
        )?;
        let speed_limits = SpeedLimitParams {
            enabled: speed.flag("enabled")?,
            engage: speed.fraction("engage")?,
            metric: speed.nonneg("metric")?,
            deceleration: speed.nonneg("deceleration")?,
            floor: speed.fraction("floor")?,
        };
        if speed_limits.floor >= speed_limits.engage {
            return err("\"speed_limits.floor\" must be below \"speed_limits.engage\"");
        }
        let posture = top.sub("posture", &["enabled", "gain", "metric"])?;
        let table = {
            let mut keys = BARRIER.to_vec();
            keys.push("height");
            top.sub("table", &keys)?
        };
        let pairs = {
            let mut keys = BARRIER.to_vec();
            keys.extend(["neighbour_joints", "allow"]);
            top.sub("self_collision", &keys)?
        };
        let neighbour = pairs.nonneg("neighbour_joints")?;
        if neighbour.fract() != 0.0 {
            return err("\"self_collision.neighbour_joints\" must be a whole number");
        }
        let allow = match pairs.map["allow"].as_array() {
            Some(a) => a
                .iter()
                .map(|p| match p.as_array().map(|x| x.as_slice()) {
                    Some([Value::String(a), Value::String(b)]) => Ok((a.clone(), b.clone())),
                    _ => err(format!(
                        "\"self_collision.allow\" entries must be pairs of link-name prefixes, got {p}"
                    )),
                })
                .collect::<Result<Vec<_>, _>>()?,
            None => return err("\"self_collision.allow\" must be a list of [prefix, prefix] pairs"),
        };
        let damping = top.sub("damping", &["base", "goal", "goal_radius", "max"])?;
        let energy = top.sub(
            "energy",
            &["execution_speed", "regulation_start", "regulation_rate"],
        )?;
        let cfg = FabricConfig {
            palm_frame: top.string("palm_frame")?,
            hand_joints: top.strings("hand_joints")?,
            default_config: top.nums("default_config")?,
            dt: top.pos("dt")?,
            base_metric: top.pos("base_metric")?,
            position: attractor_params(&top.sub("position", &ATTRACTOR)?)?,
            orientation,
            limits: barrier_params(&top.sub("limits", &BARRIER)?)?,
            speed_limits,
            posture: PostureParams {
                enabled: posture.flag("enabled")?,
                gain: posture.nonneg("gain")?,
                metric: posture.nonneg("metric")?,
            },
            fingers: attractor_params(&top.sub("fingers", &ATTRACTOR)?)?,
            collision: CollisionParams {
                table: barrier_params(&table)?,
                table_height: table.num("height")?,
                pairs: barrier_params(&pairs)?,
                neighbour_joints: neighbour as usize,
                allow,
            },
            damping: DampingParams {
                base: damping.nonneg("base")?,
                goal: damping.nonneg("goal")?,
                goal_radius: damping.pos("goal_radius")?,
                max: damping.pos("max")?,
            },
            energy: EnergyParams {
                execution_speed: energy.pos("execution_speed")?,
                regulation_start: energy.fraction("regulation_start")?,
                regulation_rate: energy.pos("regulation_rate")?,
            },
        };
        Ok(cfg)
    }

    /// The configuration as a complete JSON document (without comments).
    pub fn to_json(&self) -> String {
        let att = |a: &AttractorParams| {
            json!({"enabled": a.enabled, "gain": a.gain, "sharpness": a.sharpness,
                   "metric_far": a.metric_far, "metric_near": a.metric_near,
                   "metric_radius": a.metric_radius, "damping": a.damping})
        };
        let bar = |b: &BarrierParams| {
            json!({"enabled": b.enabled, "engage": b.engage, "metric": b.metric,
                   "repulsion": b.repulsion, "bending": b.bending, "braking": b.braking, "damping": b.damping,
                   "floor": b.floor})
        };
        let mut orientation = att(&self.orientation.attractor);
        orientation["length"] = json!(self.orientation.length);
        let c = &self.collision;
        let mut table = bar(&c.table);
        table["height"] = json!(c.table_height);
        let mut pairs = bar(&c.pairs);
        pairs["neighbour_joints"] = json!(c.neighbour_joints);
        pairs["allow"] = json!(c.allow.iter().map(|(a, b)| [a, b]).collect::<Vec<_>>());
        let s = &self.speed_limits;
        let v = json!({
            "palm_frame": self.palm_frame,
            "hand_joints": self.hand_joints,
            "default_config": self.default_config,
            "dt": self.dt,
            "base_metric": self.base_metric,
            "position": att(&self.position),
            "orientation": orientation,
            "limits": bar(&self.limits),
            "speed_limits": {"enabled": s.enabled, "engage": s.engage, "metric": s.metric,
                             "deceleration": s.deceleration, "floor": s.floor},
            "posture": {"enabled": self.posture.enabled, "gain": self.posture.gain,
                        "metric": self.posture.metric},
            "fingers": att(&self.fingers),
            "table": table,
            "self_collision": pairs,
            "damping": {"base": self.damping.base, "goal": self.damping.goal,
                        "goal_radius": self.damping.goal_radius, "max": self.damping.max},
            "energy": {"execution_speed": self.energy.execution_speed,
                       "regulation_start": self.energy.regulation_start,
                       "regulation_rate": self.energy.regulation_rate},
        });
        serde_json::to_string_pretty(&v).expect("a JSON value serialises")
    }
}
