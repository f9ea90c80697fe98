//! The dVRK link: CRTK commands and arm state over the sawSocketStreamer UDP JSON protocol,
//! the client the release scheduler uses, and a simulated arm that speaks the same protocol.
//!
//! Owns: the messages ([`message`]), the JSON codec ([`codec`]), the `[dvrk]` configuration
//! ([`config`]), the client's pure receive core ([`link`]: source pinning, arm state,
//! completion rule, pose plausibility, latched arm errors, readiness) and its one-socket UDP
//! shell ([`client`]), the simulated arm's pure motion model
//! ([`sim_model`]) and its UDP shell ([`sim`]), its counters (declared with
//! [`crate::counters`]) and the errors ([`error`]). May not touch: the platform, the
//! estimator, the scheduler's decisions (it reports completions; the scheduler learns from
//! them), any other configuration section.
//!
//! # Protocol
//!
//! One JSON object per UDP datagram, `{"<name>": payload}`, at most [`codec::MAX_DATAGRAM`]
//! (1023) bytes: the streamer reads commands into a 1 KiB buffer it NUL-terminates.
//!
//! | direction | name | payload (cisst type) |
//! |---|---|---|
//! | → arm | `move_cp`, `servo_cp` | `{"Goal": {"Rotation": [[..],[..],[..]], "Translation": [x, y, z]}}` in m (`prmPositionCartesianSet`) |
//! | → arm | `jaw/move_jp` | `{"Goal": [angle_rad]}` (`prmPositionJointSet`) |
//! | → arm | `hold` | `""` (void command) |
//! | ← arm, periodic | `measured_cp` | `{"Position": {"Rotation", "Translation"}, "Valid", "Timestamp", "MovingFrame", "ReferenceFrame", …}` (`prmPositionCartesianGet`) |
//! | ← arm, periodic and on change | `operating_state` | `{"State": "ENABLED" (cisst ≥ 1.3) or 0‥4 (1.2.x: UNDEFINED, DISABLED, ENABLED, PAUSED, FAULT), "IsHomed", "IsBusy", …}` (`prmOperatingState`) |
//! | ← arm, periodic | `jaw/measured_js` | `{"Name": ["jaw"], "Position": [angle_rad], "Velocity": null, "Effort": null, …}` (`prmStateJoint`) |
//! | ← arm, event | `error`, `warning` | `{"Message": "PSM1: unable to solve inverse kinematics", "Counter", "Timestamp"}` (`mtsMessage`) |
//!
//! The streamer's socket is never bound to a port: it sends from an ephemeral port, first
//! to the `ip`/`port` of its configuration (= `dvrk.listen`), then to the source of the last
//! datagram it received (`osaSocket::Receive`). So the client receives and sends on one
//! socket bound to `dvrk.listen`, accepts datagrams from the streamer's address only
//! (`dvrk.streamer`, its port pinned at first contact when 0) and sends commands there only.
//!
//! # Streamer configuration
//!
//! `firmware_cfg/dvrk-streamer.json` is the `mtsSocketStreamer` configuration file that
//! matches the defaults: `ip`/`port` = the controller box's `dvrk.listen` (127.0.0.1:48060 by
//! default: change `ip` to the box's address on the dVRK network), `read-commands`
//! `measured_cp`, `operating_state` and `jaw/measured_js`, `write-commands` `move_cp`,
//! `servo_cp` and `jaw/move_jp`, `void-commands` `hold`, `write-events` `operating_state`,
//! `error` and `warning` (the message events of the arm's interface).
//! Load it with the dVRK console's component manager (`-m manager.json`), a component of
//! `"shared-library": "sawSocketStreamer"`, `"class-name": "mtsSocketStreamer"`,
//! `"constructor-arg": {"Name": "streamerPSM1", "Period": 0.01}` (100 Hz), `"configure-parameter":
//! "dvrk-streamer.json"`, its `Required` interface connected to the arm's (`PSM1`) `Arm`
//! provided interface.
//!
//! # Use
//!
//! [`start`] binds the client and, when `dvrk.backend = "sim"`, the simulated arm; the release
//! thread then owns the [`ArmClient`]: [`ArmClient::move_cp`] (non-blocking, allocation-free)
//! returns a command id, [`ArmClient::try_completion`] yields a [`Completion`] (`sent_ns`,
//! `done_ns`) when the arm was busy after the command and went idle at its goal, or a
//! [`CommandFailure`] (fault, not homed, not enabled, arm error, link fault, timeout),
//! [`ArmClient::state`] is the latest [`ArmState`] (with any latched [`LinkFault`]),
//! [`ArmClient::health`] says whether the arm can move now, with a typed [`ArmError`], and
//! [`ArmClient::counter_reader`] reports the counters from any thread.

pub mod client;
pub mod codec;
pub mod config;
pub mod error;
pub mod link;
pub mod message;
pub mod sim;
pub mod sim_model;

pub use client::{ArmClient, CounterReader, SendCounters, StateReader};
pub use codec::{DecodeError, EncodeError, MAX_DATAGRAM};
pub use config::{DvrkConfig, LatencyConfig, ServoChange, SimArmConfig, SimFault};
pub use error::{ArmError, ArmText, CommandFailure, LinkFault, StartError};
pub use link::{ArmState, Completion, CompletionEvent, Goal, LinkChecks, LinkCounters};
pub use message::{ArmMode, ArmPose, Command, CommandKind, OperatingState};
pub use sim::{SimArmHandle, SimCounters};
pub use sim_model::{JointLimits, SimArmModel, move_duration_s};

/// A running link: the client and, with `dvrk.backend = "sim"`, the simulated arm behind it.
#[derive(Debug)]
pub struct DvrkLink {
    pub client: ArmClient,
    pub sim: Option<SimArmHandle>,
}

/// Start the link for `cfg`: the client on `dvrk.listen` and, when `dvrk.backend = "sim"`,
/// the simulated arm `arm` (the simulator's `[arm]`, read only then) on an ephemeral port of `dvrk.streamer`'s IP reporting to the client. `clock` returns
/// CLOCK_MONOTONIC ns (e.g. `|| MonotonicClock.now_ns()`). Does not wait for the arm: see
/// [`ArmClient::wait_ready`].
pub fn start<C>(cfg: &DvrkConfig, arm: &SimArmConfig, clock: C) -> Result<DvrkLink, StartError>
where
    C: Fn() -> u64 + Send + Clone + 'static,
{
    let client = ArmClient::start(cfg, clock.clone())?;
    let sim = if cfg.backend == crate::peer::PeerBackend::Sim {
        let bind = cfg.streamer_addr().map_err(StartError::config)?;
        Some(sim::spawn(arm, &cfg.arm, bind, client.local_addr(), clock)?)
    } else {
        None
    };
    Ok(DvrkLink { client, sim })
}

impl DvrkLink {
    /// Stop the simulated arm (if any) and the client; the client's final counters.
    pub fn stop(self) -> Result<LinkCounters, StartError> {
        if let Some(sim) = self.sim {
            sim.stop()?;
        }
        self.client.stop()
    }
}
