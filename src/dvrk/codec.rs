//! The sawSocketStreamer JSON codec: one JSON object per UDP datagram, `{"<command>": payload}`,
//! each datagram at most [`MAX_DATAGRAM`] bytes.
//!
//! Owns the byte format in both directions and nothing else (pure, no I/O):
//! - commands to the arm, encoded into a caller's fixed buffer without allocating
//!   ([`encode_command`]; the release thread calls it): `{"move_cp":{"Goal":{"Rotation":
//!   [[..],[..],[..]],"Translation":[x,y,z]}}}`, the same for `servo_cp`,
//!   `{"jaw/move_jp":{"Goal":[angle]}}` and the void command `{"hold":""}`;
//! - the arm's reports, decoded with serde_json into typed messages ([`decode_reports`]):
//!   `measured_cp` (`prmPositionCartesianGet`: `Position` frame, `Valid`), `operating_state`
//!   (`prmOperatingState`: `State` as the cisst enum integer or its name, `IsHomed`,
//!   `IsBusy`), `jaw/measured_js` (`prmStateJoint`: `Position[0]`; `Name`, `Velocity`,
//!   `Effort`, `null` when empty, are skipped) and the arm's `error`/`warning`/`status` events
//!   (`mtsMessage`'s `Message`, or a bare string). The current streamer
//!   sends one read command per datagram, older ones all of them in one object: both decode.
//!   Keys the controller does not use are counted and skipped; anything malformed rejects the
//!   datagram with a [`DecodeError`] saying why, for the caller to count.
//! - the simulated arm's side of the same protocol: [`decode_command`] and the report
//!   encoders [`encode_measured_cp`], [`encode_operating_state`] (`State` as a name;
//!   [`encode_operating_state_as`] for either [`StateEncoding`]), [`encode_jaw_measured_js`]
//!   and [`encode_message_event`].

use super::error::ArmText;
use super::message::{
    ArmMode, ArmPose, Command, CommandKind, OperatingState, RECEIVE_ROTATION_TOLERANCE,
    SEND_ROTATION_TOLERANCE,
};
use serde::de::{self, DeserializeSeed, IgnoredAny, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
use std::fmt;
use std::io::{self, Write};
use thiserror::Error;

/// Largest datagram either side sends or accepts. The streamer reads commands into a 1024-byte
/// buffer and NUL-terminates it, so 1023 bytes is the most it can take.
pub const MAX_DATAGRAM: usize = 1023;

/// Length of the longest arm name the report encoders accept (it appears twice in measured_cp).
pub const MAX_ARM_NAME: usize = 32;

/// The streamer report names the controller reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ReportKey {
    MeasuredCp,
    OperatingState,
    JawMeasuredJs,
    /// The arm's `error` message event (`mtsMessage`, or a bare string from older cisst).
    Error,
    /// The arm's `warning` message event.
    Warning,
    /// The arm's `status` message event.
    Status,
}

impl ReportKey {
    pub fn name(self) -> &'static str {
        match self {
            ReportKey::MeasuredCp => "measured_cp",
            ReportKey::OperatingState => "operating_state",
            ReportKey::JawMeasuredJs => "jaw/measured_js",
            ReportKey::Error => "error",
            ReportKey::Warning => "warning",
            ReportKey::Status => "status",
        }
    }
}

impl fmt::Display for ReportKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why an outgoing message could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum EncodeError {
    #[error("{kind}: goal has a non-finite value")]
    NotFinite { kind: CommandKind },
    #[error("{kind}: goal rotation is not a proper rotation matrix (RᵀR ≠ I or det ≤ 0)")]
    NotARotation { kind: CommandKind },
    #[error("message longer than the {MAX_DATAGRAM}-byte datagram limit")]
    TooLarge,
    #[error("arm name is empty, longer than {MAX_ARM_NAME} bytes or not [A-Za-z0-9_-]")]
    BadArmName,
}

/// Why an incoming datagram was rejected (each reason has its own counter).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum DecodeError {
    #[error("empty datagram")]
    Empty,
    #[error("datagram of {len} bytes exceeds {MAX_DATAGRAM}")]
    TooLarge { len: usize },
    #[error("not JSON (syntax error, truncated or not UTF-8)")]
    NotJson,
    #[error("JSON but not an object")]
    NotAnObject,
    #[error("object with no key this side understands")]
    NoKnownKey,
    #[error("{key}: payload does not have the expected fields or types")]
    BadPayload { key: &'static str },
    #[error("{key}: the streamer marked it invalid (\"Valid\": false)")]
    NotValid { key: &'static str },
    #[error("{key}: rotation is not a proper rotation matrix")]
    NotARotation { key: &'static str },
    #[error("more than one command in one datagram")]
    MultipleCommands,
}

/// The reports one datagram carried.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Reports {
    pub measured_cp: Option<ArmPose>,
    pub operating_state: Option<OperatingState>,
    pub jaw_position_rad: Option<f64>,
    /// The arm's `error` event text.
    pub error: Option<ArmText>,
    /// The arm's `warning` event text.
    pub warning: Option<ArmText>,
    /// A `status` event came (its text is not used).
    pub status: bool,
    /// Keys skipped because the controller does not use them (e.g. `measured_js`).
    pub unknown_keys: u32,
}

/// An `io::Write` over a fixed slice: writing past its end fails instead of growing.
#[derive(Debug)]
pub struct SliceWriter<'a> {
    buf: &'a mut [u8],
    len: usize,
}

impl<'a> SliceWriter<'a> {
    pub fn new(buf: &'a mut [u8]) -> Self {
        SliceWriter { buf, len: 0 }
    }

    /// Bytes written so far.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl Write for SliceWriter<'_> {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        let end = self.len + data.len();
        if end > self.buf.len() {
            // `From<ErrorKind>` builds the error without allocating.
            return Err(io::ErrorKind::WriteZero.into());
        }
        self.buf[self.len..end].copy_from_slice(data);
        self.len = end;
        Ok(data.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

#[derive(Serialize)]
struct GoalFrame<'a> {
    #[serde(rename = "Goal")]
    goal: &'a ArmPose,
}

#[derive(Serialize)]
struct GoalJoint {
    #[serde(rename = "Goal")]
    goal: [f64; 1],
}

#[derive(Serialize)]
struct MoveCpOut<'a> {
    move_cp: GoalFrame<'a>,
}

#[derive(Serialize)]
struct ServoCpOut<'a> {
    servo_cp: GoalFrame<'a>,
}

#[derive(Serialize)]
struct JawMoveJpOut {
    #[serde(rename = "jaw/move_jp")]
    jaw_move_jp: GoalJoint,
}

#[derive(Serialize)]
struct HoldOut {
    hold: &'static str,
}

fn write_json<T: Serialize>(value: &T, buf: &mut [u8; MAX_DATAGRAM]) -> Result<usize, EncodeError> {
    let mut w = SliceWriter::new(buf);
    // Only a full buffer can fail here (the values were checked finite); the bounded sizes
    // of the messages make that unreachable, but it is still an error, never a panic.
    serde_json::to_writer(&mut w, value).map_err(|_| EncodeError::TooLarge)?;
    Ok(w.len())
}

fn check_goal(kind: CommandKind, goal: &ArmPose) -> Result<(), EncodeError> {
    if !goal.is_finite() {
        return Err(EncodeError::NotFinite { kind });
    }
    if !goal.is_rotation(SEND_ROTATION_TOLERANCE) {
        return Err(EncodeError::NotARotation { kind });
    }
    Ok(())
}

/// Encode `cmd` into `buf`; returns the datagram length. Allocation-free.
pub fn encode_command(cmd: &Command, buf: &mut [u8; MAX_DATAGRAM]) -> Result<usize, EncodeError> {
    match cmd {
        Command::MoveCp(goal) => {
            check_goal(CommandKind::MoveCp, goal)?;
            write_json(
                &MoveCpOut {
                    move_cp: GoalFrame { goal },
                },
                buf,
            )
        }
        Command::ServoCp(goal) => {
            check_goal(CommandKind::ServoCp, goal)?;
            write_json(
                &ServoCpOut {
                    servo_cp: GoalFrame { goal },
                },
                buf,
            )
        }
        Command::JawMoveJp(angle) => {
            if !angle.is_finite() {
                return Err(EncodeError::NotFinite {
                    kind: CommandKind::JawMoveJp,
                });
            }
            let jaw_move_jp = GoalJoint { goal: [*angle] };
            write_json(&JawMoveJpOut { jaw_move_jp }, buf)
        }
        Command::Hold => write_json(&HoldOut { hold: "" }, buf),
    }
}

// ---- reports (arm → controller) ------------------------------------------------------------

fn default_valid() -> bool {
    true
}

#[derive(Deserialize)]
struct MeasuredCpIn {
    #[serde(rename = "Position")]
    position: ArmPose,
    #[serde(rename = "Valid", default = "default_valid")]
    valid: bool,
}

struct ModeIn(ArmMode);

impl<'de> Deserialize<'de> for ModeIn {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = ModeIn;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a prmOperatingState State: 0..=4 or its name")
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<ModeIn, E> {
                ArmMode::from_code(v)
                    .map(ModeIn)
                    .ok_or_else(|| E::custom("State out of range"))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<ModeIn, E> {
                u64::try_from(v)
                    .map_err(|_| E::custom("State out of range"))
                    .and_then(|v| self.visit_u64(v))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<ModeIn, E> {
                ArmMode::from_name(v)
                    .map(ModeIn)
                    .ok_or_else(|| E::custom("unknown State name"))
            }
        }
        d.deserialize_any(V)
    }
}

#[derive(Deserialize)]
struct OperatingStateIn {
    #[serde(rename = "State")]
    state: ModeIn,
    #[serde(rename = "IsHomed")]
    is_homed: bool,
    #[serde(rename = "IsBusy")]
    is_busy: bool,
    #[serde(rename = "Valid", default = "default_valid")]
    valid: bool,
}

#[derive(Deserialize)]
struct StateJointIn {
    #[serde(rename = "Position")]
    position: [f64; 1],
    #[serde(rename = "Valid", default = "default_valid")]
    valid: bool,
}

/// An `mtsMessage` payload (`{"Message": "...", "Counter": n, "Timestamp": t}`) or, from
/// cisst before 1.1, the bare `std::string` the message events carried then.
struct MessageIn(ArmText);

impl<'de> Deserialize<'de> for MessageIn {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Text(ArmText);
        impl<'de> Deserialize<'de> for Text {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                struct V;
                impl Visitor<'_> for V {
                    type Value = Text;
                    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                        f.write_str("a message string")
                    }
                    fn visit_str<E: de::Error>(self, v: &str) -> Result<Text, E> {
                        Ok(Text(ArmText::new(v)))
                    }
                }
                d.deserialize_str(V)
            }
        }
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = MessageIn;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("an mtsMessage object with a \"Message\" string, or a string")
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<MessageIn, E> {
                Ok(MessageIn(ArmText::new(v)))
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<MessageIn, A::Error> {
                let mut text = None;
                while let Some(KeyIn(key)) = map.next_key::<KeyIn<MessageField>>()? {
                    if key.is_some() {
                        text = Some(map.next_value::<Text>()?.0);
                    } else {
                        map.next_value::<IgnoredAny>()?;
                    }
                }
                text.map(MessageIn)
                    .ok_or_else(|| de::Error::missing_field("Message"))
            }
        }
        d.deserialize_any(V)
    }
}

#[derive(Clone, Copy)]
struct MessageField;

impl KeyName for MessageField {
    const ALL: &'static [Self] = &[MessageField];
    fn key_name(self) -> &'static str {
        "Message"
    }
}

/// A top-level key, recognised without allocating (escaped keys included).
struct KeyIn<K>(Option<K>);

trait KeyName: Sized + Copy + 'static {
    const ALL: &'static [Self];
    fn key_name(self) -> &'static str;
}

impl KeyName for ReportKey {
    const ALL: &'static [Self] = &[
        ReportKey::MeasuredCp,
        ReportKey::OperatingState,
        ReportKey::JawMeasuredJs,
        ReportKey::Error,
        ReportKey::Warning,
        ReportKey::Status,
    ];
    fn key_name(self) -> &'static str {
        self.name()
    }
}

impl KeyName for CommandKind {
    const ALL: &'static [Self] = &[
        CommandKind::MoveCp,
        CommandKind::ServoCp,
        CommandKind::JawMoveJp,
        CommandKind::Hold,
    ];
    fn key_name(self) -> &'static str {
        self.name()
    }
}

impl<'de, K: KeyName> Deserialize<'de> for KeyIn<K> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V<K>(std::marker::PhantomData<K>);
        impl<K: KeyName> Visitor<'_> for V<K> {
            type Value = KeyIn<K>;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a message name")
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<KeyIn<K>, E> {
                Ok(KeyIn(K::ALL.iter().copied().find(|k| k.key_name() == v)))
            }
        }
        d.deserialize_str(V(std::marker::PhantomData))
    }
}

/// Decoding state shared with the caller so a failed parse says which message failed.
struct ReportSeed<'a> {
    out: &'a mut Reports,
    current: &'a mut Option<ReportKey>,
    rejected: &'a mut Option<DecodeError>,
}

impl<'de> DeserializeSeed<'de> for ReportSeed<'_> {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for ReportSeed<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a JSON object of streamer reports")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        while let Some(KeyIn(key)) = map.next_key::<KeyIn<ReportKey>>()? {
            *self.current = key;
            match key {
                None => {
                    map.next_value::<IgnoredAny>()?;
                    self.out.unknown_keys += 1;
                }
                Some(ReportKey::MeasuredCp) => {
                    let m: MeasuredCpIn = map.next_value()?;
                    let k = ReportKey::MeasuredCp.name();
                    if !m.valid {
                        self.rejected
                            .get_or_insert(DecodeError::NotValid { key: k });
                    } else if !m.position.is_rotation(RECEIVE_ROTATION_TOLERANCE) {
                        self.rejected
                            .get_or_insert(DecodeError::NotARotation { key: k });
                    }
                    self.out.measured_cp = Some(m.position);
                }
                Some(ReportKey::OperatingState) => {
                    let s: OperatingStateIn = map.next_value()?;
                    if !s.valid {
                        self.rejected.get_or_insert(DecodeError::NotValid {
                            key: ReportKey::OperatingState.name(),
                        });
                    }
                    self.out.operating_state = Some(OperatingState {
                        mode: s.state.0,
                        is_homed: s.is_homed,
                        is_busy: s.is_busy,
                    });
                }
                Some(ReportKey::JawMeasuredJs) => {
                    let j: StateJointIn = map.next_value()?;
                    if !j.valid {
                        self.rejected.get_or_insert(DecodeError::NotValid {
                            key: ReportKey::JawMeasuredJs.name(),
                        });
                    }
                    self.out.jaw_position_rad = Some(j.position[0]);
                }
                Some(ReportKey::Error) => {
                    self.out.error = Some(map.next_value::<MessageIn>()?.0);
                }
                Some(ReportKey::Warning) => {
                    self.out.warning = Some(map.next_value::<MessageIn>()?.0);
                }
                Some(ReportKey::Status) => {
                    map.next_value::<MessageIn>()?;
                    self.out.status = true;
                }
            }
            *self.current = None;
        }
        Ok(())
    }
}

fn check_size(bytes: &[u8]) -> Result<(), DecodeError> {
    if bytes.is_empty() {
        return Err(DecodeError::Empty);
    }
    if bytes.len() > MAX_DATAGRAM {
        return Err(DecodeError::TooLarge { len: bytes.len() });
    }
    Ok(())
}

/// Map a serde_json failure to a reason: data errors inside a known message are that
/// message's bad payload, data errors outside one mean the top level was not an object.
fn classify(e: &serde_json::Error, current: Option<&'static str>) -> DecodeError {
    use serde_json::error::Category;
    match (e.classify(), current) {
        (Category::Data, Some(key)) => DecodeError::BadPayload { key },
        (Category::Data, None) => DecodeError::NotAnObject,
        _ => DecodeError::NotJson,
    }
}

/// Decode a datagram from the streamer.
pub fn decode_reports(bytes: &[u8]) -> Result<Reports, DecodeError> {
    check_size(bytes)?;
    let mut out = Reports::default();
    let mut current = None;
    let mut rejected = None;
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let seed = ReportSeed {
        out: &mut out,
        current: &mut current,
        rejected: &mut rejected,
    };
    seed.deserialize(&mut de)
        .and_then(|()| de.end())
        .map_err(|e| classify(&e, current.map(ReportKey::name)))?;
    if let Some(reason) = rejected {
        return Err(reason);
    }
    if out.measured_cp.is_none()
        && out.operating_state.is_none()
        && out.jaw_position_rad.is_none()
        && out.error.is_none()
        && out.warning.is_none()
        && !out.status
    {
        return Err(DecodeError::NoKnownKey);
    }
    Ok(out)
}

// ---- commands (controller → arm), the simulated arm's side ----------------------------------

#[derive(Deserialize)]
struct GoalFrameIn {
    #[serde(rename = "Goal")]
    goal: ArmPose,
}

#[derive(Deserialize)]
struct GoalJointIn {
    #[serde(rename = "Goal")]
    goal: [f64; 1],
}

struct CommandSeed<'a> {
    out: &'a mut Option<Command>,
    current: &'a mut Option<CommandKind>,
    unknown: &'a mut bool,
    multiple: &'a mut bool,
}

impl<'de> DeserializeSeed<'de> for CommandSeed<'_> {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for CommandSeed<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a JSON object holding one command")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let mut seen = 0usize;
        while let Some(KeyIn(key)) = map.next_key::<KeyIn<CommandKind>>()? {
            seen += 1;
            *self.current = key;
            let cmd = match key {
                None => {
                    map.next_value::<IgnoredAny>()?;
                    *self.unknown = true;
                    None
                }
                Some(CommandKind::MoveCp) => {
                    Some(Command::MoveCp(map.next_value::<GoalFrameIn>()?.goal))
                }
                Some(CommandKind::ServoCp) => {
                    Some(Command::ServoCp(map.next_value::<GoalFrameIn>()?.goal))
                }
                Some(CommandKind::JawMoveJp) => {
                    Some(Command::JawMoveJp(map.next_value::<GoalJointIn>()?.goal[0]))
                }
                Some(CommandKind::Hold) => {
                    map.next_value::<IgnoredAny>()?;
                    Some(Command::Hold)
                }
            };
            *self.current = None;
            if cmd.is_some() {
                *self.out = cmd;
            }
        }
        *self.multiple = seen > 1;
        Ok(())
    }
}

/// Decode a command datagram (what the streamer receives): exactly one known command.
pub fn decode_command(bytes: &[u8]) -> Result<Command, DecodeError> {
    check_size(bytes)?;
    let (mut out, mut current, mut unknown, mut multiple) = (None, None, false, false);
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let seed = CommandSeed {
        out: &mut out,
        current: &mut current,
        unknown: &mut unknown,
        multiple: &mut multiple,
    };
    seed.deserialize(&mut de)
        .and_then(|()| de.end())
        .map_err(|e| classify(&e, current.map(CommandKind::name)))?;
    if multiple {
        return Err(DecodeError::MultipleCommands);
    }
    let cmd = out.ok_or(DecodeError::NoKnownKey)?;
    match cmd {
        Command::MoveCp(g) | Command::ServoCp(g) if !g.is_rotation(SEND_ROTATION_TOLERANCE) => {
            Err(DecodeError::NotARotation {
                key: cmd.kind().name(),
            })
        }
        _ => Ok(cmd),
    }
}

// ---- reports, the simulated arm's side ------------------------------------------------------

#[derive(Serialize)]
struct MeasuredCpOut<'a> {
    #[serde(rename = "AutomaticTimestamp")]
    automatic_timestamp: bool,
    #[serde(rename = "MovingFrame")]
    moving_frame: &'a str,
    #[serde(rename = "Position")]
    position: &'a ArmPose,
    #[serde(rename = "ReferenceFrame")]
    reference_frame: ReferenceFrame<'a>,
    #[serde(rename = "Timestamp")]
    timestamp: f64,
    #[serde(rename = "Valid")]
    valid: bool,
}

/// `<arm>_base`, serialised without building a String.
struct ReferenceFrame<'a>(&'a str);

impl Serialize for ReferenceFrame<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(&format_args!("{}_base", self.0))
    }
}

#[derive(Serialize)]
struct MeasuredCpMsg<'a> {
    measured_cp: MeasuredCpOut<'a>,
}

/// How `prmOperatingState::State` is written: cisst 1.3 and later write the enum's name
/// (`"ENABLED"`), cisst 1.2.x its integer value (`2`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StateEncoding {
    #[default]
    Name,
    Integer,
}

#[derive(Serialize)]
#[serde(untagged)]
enum StateOut {
    Name(&'static str),
    Integer(u8),
}

#[derive(Serialize)]
struct OperatingStateOut {
    #[serde(rename = "AutomaticTimestamp")]
    automatic_timestamp: bool,
    #[serde(rename = "IsBusy")]
    is_busy: bool,
    #[serde(rename = "IsHomed")]
    is_homed: bool,
    #[serde(rename = "State")]
    state: StateOut,
    #[serde(rename = "Timestamp")]
    timestamp: f64,
    #[serde(rename = "Valid")]
    valid: bool,
}

#[derive(Serialize)]
struct OperatingStateMsg {
    operating_state: OperatingStateOut,
}

#[derive(Serialize)]
struct StateJointOut {
    #[serde(rename = "AutomaticTimestamp")]
    automatic_timestamp: bool,
    #[serde(rename = "Effort")]
    effort: [f64; 1],
    #[serde(rename = "Name")]
    name: [&'static str; 1],
    #[serde(rename = "Position")]
    position: [f64; 1],
    #[serde(rename = "Timestamp")]
    timestamp: f64,
    #[serde(rename = "Valid")]
    valid: bool,
    #[serde(rename = "Velocity")]
    velocity: [f64; 1],
}

#[derive(Serialize)]
struct JawMeasuredJsMsg {
    #[serde(rename = "jaw/measured_js")]
    jaw_measured_js: StateJointOut,
}

fn check_arm_name(arm: &str) -> Result<(), EncodeError> {
    let ok = !arm.is_empty()
        && arm.len() <= MAX_ARM_NAME
        && arm
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(EncodeError::BadArmName)
    }
}

/// `{"measured_cp": …}` as the streamer sends it; `timestamp_s` is the arm's own clock.
pub fn encode_measured_cp(
    arm: &str,
    pose: &ArmPose,
    timestamp_s: f64,
    buf: &mut [u8; MAX_DATAGRAM],
) -> Result<usize, EncodeError> {
    check_arm_name(arm)?;
    if !pose.is_finite() || !timestamp_s.is_finite() {
        return Err(EncodeError::NotFinite {
            kind: CommandKind::MoveCp,
        });
    }
    let msg = MeasuredCpMsg {
        measured_cp: MeasuredCpOut {
            automatic_timestamp: false,
            moving_frame: arm,
            position: pose,
            reference_frame: ReferenceFrame(arm),
            timestamp: timestamp_s,
            valid: true,
        },
    };
    write_json(&msg, buf)
}

/// `{"operating_state": …}` as the streamer sends it (periodically and as an event), with
/// `State` as its name (cisst ≥ 1.3).
pub fn encode_operating_state(
    state: &OperatingState,
    timestamp_s: f64,
    buf: &mut [u8; MAX_DATAGRAM],
) -> Result<usize, EncodeError> {
    encode_operating_state_as(state, timestamp_s, StateEncoding::Name, buf)
}

/// [`encode_operating_state`] with `State` written as `encoding` says.
pub fn encode_operating_state_as(
    state: &OperatingState,
    timestamp_s: f64,
    encoding: StateEncoding,
    buf: &mut [u8; MAX_DATAGRAM],
) -> Result<usize, EncodeError> {
    let msg = OperatingStateMsg {
        operating_state: OperatingStateOut {
            automatic_timestamp: false,
            is_busy: state.is_busy,
            is_homed: state.is_homed,
            state: match encoding {
                StateEncoding::Name => StateOut::Name(state.mode.name()),
                StateEncoding::Integer => StateOut::Integer(state.mode.code()),
            },
            timestamp: if timestamp_s.is_finite() {
                timestamp_s
            } else {
                0.0
            },
            valid: true,
        },
    };
    write_json(&msg, buf)
}

/// `{"jaw/measured_js": …}` as the streamer sends it.
pub fn encode_jaw_measured_js(
    position_rad: f64,
    velocity_rad_per_s: f64,
    timestamp_s: f64,
    buf: &mut [u8; MAX_DATAGRAM],
) -> Result<usize, EncodeError> {
    if !(position_rad.is_finite() && velocity_rad_per_s.is_finite() && timestamp_s.is_finite()) {
        return Err(EncodeError::NotFinite {
            kind: CommandKind::JawMoveJp,
        });
    }
    let msg = JawMeasuredJsMsg {
        jaw_measured_js: StateJointOut {
            automatic_timestamp: false,
            effort: [0.0],
            name: ["jaw"],
            position: [position_rad],
            timestamp: timestamp_s,
            valid: true,
            velocity: [velocity_rad_per_s],
        },
    };
    write_json(&msg, buf)
}

#[derive(Serialize)]
struct MessageOut<'a> {
    #[serde(rename = "Counter")]
    counter: u64,
    #[serde(rename = "Message")]
    message: &'a str,
    #[serde(rename = "Timestamp")]
    timestamp: f64,
}

/// The arm's message event (`key` is [`ReportKey::Error`], `Warning` or `Status`) as the
/// streamer forwards it: `{"error": {"Counter": n, "Message": "...", "Timestamp": t}}`.
pub fn encode_message_event(
    key: ReportKey,
    message: &str,
    counter: u64,
    timestamp_s: f64,
    buf: &mut [u8; MAX_DATAGRAM],
) -> Result<usize, EncodeError> {
    let payload = MessageOut {
        counter,
        message,
        timestamp: if timestamp_s.is_finite() {
            timestamp_s
        } else {
            0.0
        },
    };
    let mut w = SliceWriter::new(buf);
    let mut map = serde_json::Serializer::new(&mut w);
    let r = {
        use serde::ser::{SerializeMap, Serializer};
        (&mut map).serialize_map(Some(1)).and_then(|mut m| {
            m.serialize_entry(key.name(), &payload)?;
            m.end()
        })
    };
    r.map_err(|_| EncodeError::TooLarge)?;
    Ok(w.len())
}
