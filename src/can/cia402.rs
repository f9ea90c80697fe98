//! CiA 402 (drives and motion control) power state machine, pure: statusword
//! decoding into the eight states, the controlword commands, the master's next
//! command to walk a drive from any state to Operation enabled (fault reset on a
//! rising edge of bit 7), and the drive-side transition function the simulated drive
//! uses, so master and drive are tested against one definition.

/// Object indices used by the CSP profile.
pub mod obj {
    pub const CONTROLWORD: u16 = 0x6040;
    pub const STATUSWORD: u16 = 0x6041;
    /// CiA 402 error code: the last fault's EMCY code, 0 when none.
    pub const ERROR_CODE: u16 = 0x603F;
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    pub const MODES_DISPLAY: u16 = 0x6061;
    pub const POSITION_ACTUAL: u16 = 0x6064;
    pub const TARGET_POSITION: u16 = 0x607A;
    pub const INTERPOLATION_PERIOD: u16 = 0x60C2;
    /// Software position limits: sub 1 min, sub 2 max (INTEGER32, position units).
    pub const SOFTWARE_POSITION_LIMIT: u16 = 0x607D;
    /// Following error window (UNSIGNED32, position units; 0xFFFF_FFFF switches it off).
    pub const FOLLOWING_ERROR_WINDOW: u16 = 0x6065;
    /// Max profile velocity (UNSIGNED32, velocity units: position units per second).
    pub const MAX_PROFILE_VELOCITY: u16 = 0x607F;
    /// Cyclic synchronous position mode.
    pub const MODE_CSP: u8 = 8;
}

/// Controlword commands (CiA 402 table).
pub mod cw {
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    pub const QUICK_STOP: u16 = 0x0002;
    pub const SHUTDOWN: u16 = 0x0006;
    pub const SWITCH_ON: u16 = 0x0007;
    pub const ENABLE_OPERATION: u16 = 0x000F;
    pub const FAULT_RESET: u16 = 0x0080;
}

/// The power states of a CiA 402 drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

impl State {
    /// Decodes the state bits of a statusword; None for a combination the standard
    /// does not define.
    pub fn from_statusword(sw: u16) -> Option<State> {
        let s = match sw & 0x4F {
            0x00 => State::NotReadyToSwitchOn,
            0x40 => State::SwitchOnDisabled,
            0x0F => State::FaultReactionActive,
            0x08 => State::Fault,
            _ => match sw & 0x6F {
                0x21 => State::ReadyToSwitchOn,
                0x23 => State::SwitchedOn,
                0x27 => State::OperationEnabled,
                0x07 => State::QuickStopActive,
                _ => return None,
            },
        };
        Some(s)
    }

    /// The statusword state bits for this state (bit 4 voltage enabled set when the
    /// power stage is on; bit 5 quick stop is active-low, set except in Quick stop).
    pub fn statusword_bits(self) -> u16 {
        match self {
            State::NotReadyToSwitchOn => 0x0000,
            State::SwitchOnDisabled => 0x0040,
            State::ReadyToSwitchOn => 0x0021,
            State::SwitchedOn => 0x0033,
            State::OperationEnabled => 0x0037,
            State::QuickStopActive => 0x0017,
            State::FaultReactionActive => 0x001F,
            State::Fault => 0x0008,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            State::NotReadyToSwitchOn => "Not ready to switch on",
            State::SwitchOnDisabled => "Switch on disabled",
            State::ReadyToSwitchOn => "Ready to switch on",
            State::SwitchedOn => "Switched on",
            State::OperationEnabled => "Operation enabled",
            State::QuickStopActive => "Quick stop active",
            State::FaultReactionActive => "Fault reaction active",
            State::Fault => "Fault",
        }
    }
}

/// Statusword bit 12 in CSP: the drive follows the target.
pub const SW_TARGET_FOLLOWED: u16 = 1 << 12;
/// Statusword bit 13 in CSP: following error.
pub const SW_FOLLOWING_ERROR: u16 = 1 << 13;
/// Statusword bit 11: internal limit active (here: the target was clamped to 0x607D).
pub const SW_INTERNAL_LIMIT: u16 = 1 << 11;

/// The master's next controlword to walk towards Operation enabled, given the drive's
/// state and the controlword last sent (fault reset needs a 0→1 edge of bit 7).
/// Returns None when the drive is enabled or in a transient state to wait out.
pub fn next_command(state: State, last_cw: u16) -> Option<u16> {
    match state {
        State::OperationEnabled | State::NotReadyToSwitchOn | State::FaultReactionActive => None,
        State::Fault if last_cw & cw::FAULT_RESET != 0 => Some(cw::DISABLE_VOLTAGE),
        State::Fault => Some(cw::FAULT_RESET),
        State::SwitchOnDisabled => Some(cw::SHUTDOWN),
        State::ReadyToSwitchOn => Some(cw::SWITCH_ON),
        State::SwitchedOn => Some(cw::ENABLE_OPERATION),
        State::QuickStopActive => Some(cw::DISABLE_VOLTAGE),
    }
}

/// Drive side: the state after receiving `cw` in `state` (`prev_cw` for the fault
/// reset edge). Transitions follow the CiA 402 state diagram; unknown commands keep
/// the state.
pub fn drive_transition(state: State, cw: u16, prev_cw: u16) -> State {
    let cmd_disable_voltage = cw & 0x02 == 0;
    let cmd_quick_stop = cw & 0x06 == 0x02;
    let cmd_shutdown = cw & 0x87 == 0x06;
    let cmd_switch_on = cw & 0x8F == 0x07;
    let cmd_enable = cw & 0x8F == 0x0F;
    match state {
        State::Fault => {
            if cw & 0x80 != 0 && prev_cw & 0x80 == 0 {
                State::SwitchOnDisabled
            } else {
                State::Fault
            }
        }
        State::NotReadyToSwitchOn | State::FaultReactionActive => state,
        State::SwitchOnDisabled if cmd_shutdown => State::ReadyToSwitchOn,
        State::SwitchOnDisabled => state,
        State::ReadyToSwitchOn if cmd_disable_voltage || cmd_quick_stop => State::SwitchOnDisabled,
        State::ReadyToSwitchOn if cmd_switch_on => State::SwitchedOn,
        State::ReadyToSwitchOn if cmd_enable => State::OperationEnabled,
        State::ReadyToSwitchOn => state,
        State::SwitchedOn if cmd_disable_voltage || cmd_quick_stop => State::SwitchOnDisabled,
        State::SwitchedOn if cmd_shutdown => State::ReadyToSwitchOn,
        State::SwitchedOn if cmd_enable => State::OperationEnabled,
        State::SwitchedOn => state,
        State::OperationEnabled if cmd_disable_voltage => State::SwitchOnDisabled,
        State::OperationEnabled if cmd_quick_stop => State::QuickStopActive,
        State::OperationEnabled if cmd_shutdown => State::ReadyToSwitchOn,
        State::OperationEnabled if cmd_switch_on => State::SwitchedOn,
        State::OperationEnabled => state,
        State::QuickStopActive if cmd_disable_voltage => State::SwitchOnDisabled,
        State::QuickStopActive => state,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [State; 8] = [
        State::NotReadyToSwitchOn,
        State::SwitchOnDisabled,
        State::ReadyToSwitchOn,
        State::SwitchedOn,
        State::OperationEnabled,
        State::QuickStopActive,
        State::FaultReactionActive,
        State::Fault,
    ];

    #[test]
    fn statusword_round_trips_every_state_with_other_bits_set() {
        for s in ALL {
            assert_eq!(
                State::from_statusword(s.statusword_bits()),
                Some(s),
                "{}",
                s.name()
            );
            // manufacturer / mode bits must not change the decoded state
            assert_eq!(
                State::from_statusword(s.statusword_bits() | 0xFE80 & !0x6F | 0x1200),
                Some(s)
            );
        }
        assert_eq!(
            State::from_statusword(0x0237),
            Some(State::OperationEnabled)
        );
        assert_eq!(State::from_statusword(0x0001), None);
    }

    #[test]
    fn walk_reaches_operation_enabled_from_every_stable_state() {
        for start in [
            State::SwitchOnDisabled,
            State::ReadyToSwitchOn,
            State::SwitchedOn,
            State::QuickStopActive,
            State::Fault,
        ] {
            let (mut s, mut last) = (start, 0u16);
            let mut steps = 0;
            while let Some(c) = next_command(s, last) {
                s = drive_transition(s, c, last);
                last = c;
                steps += 1;
                assert!(steps < 8, "walk from {} did not converge", start.name());
            }
            assert_eq!(s, State::OperationEnabled, "from {}", start.name());
        }
    }

    #[test]
    fn fault_reset_needs_a_rising_edge() {
        assert_eq!(
            drive_transition(State::Fault, cw::FAULT_RESET, cw::FAULT_RESET),
            State::Fault
        );
        assert_eq!(
            drive_transition(State::Fault, cw::FAULT_RESET, 0),
            State::SwitchOnDisabled
        );
        assert_eq!(next_command(State::Fault, 0), Some(cw::FAULT_RESET));
        assert_eq!(
            next_command(State::Fault, cw::FAULT_RESET),
            Some(cw::DISABLE_VOLTAGE)
        );
    }

    #[test]
    fn quick_stop_from_operation_enabled() {
        assert_eq!(
            drive_transition(
                State::OperationEnabled,
                cw::QUICK_STOP,
                cw::ENABLE_OPERATION
            ),
            State::QuickStopActive
        );
        assert_eq!(
            drive_transition(State::QuickStopActive, cw::ENABLE_OPERATION, cw::QUICK_STOP),
            State::QuickStopActive
        );
        assert_eq!(
            drive_transition(State::QuickStopActive, cw::DISABLE_VOLTAGE, cw::QUICK_STOP),
            State::SwitchOnDisabled
        );
        assert_eq!(
            drive_transition(State::SwitchOnDisabled, cw::ENABLE_OPERATION, 0),
            State::SwitchOnDisabled
        );
    }
}
