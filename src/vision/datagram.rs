//! The versioned, fixed-size, little-endian UDP observation datagram: version 1 (76 bytes)
//! and version 2 (the same 76 bytes with version = 2, then a 16-byte truncated HMAC-SHA256
//! tag over them, 92 bytes; see [`super::auth`]).
//!
//! Owns the wire format between a camera/tracker and the controller, in both directions:
//! [`encode`] / [`encode_signed`] for senders and tests, [`decode_with`] for the ingest
//! thread. Pure code, no allocation. The same table lives in `src/vision/DATAGRAM.md`.
//!
//! | offset | size | type      | field   | meaning |
//! |-------:|-----:|-----------|---------|---------|
//! | 0      | 4    | `[u8; 4]` | magic   | ASCII `ISOB` |
//! | 4      | 2    | `u16`     | version | `1` |
//! | 6      | 1    | `u8`      | valid   | bit *i* = axis *i* measured (x, y, z, roll, pitch, yaw); bits 6–7 zero |
//! | 7      | 1    | `u8`      | reserved| zero |
//! | 8      | 8    | `u64`     | seq     | sequence number |
//! | 16     | 8    | `u64`     | t_ns    | capture time, ns, CLOCK_MONOTONIC (sender's clock) |
//! | 24     | 48   | `6 × f64` | pose    | x, y, z (m), roll, pitch, yaw (rad) |
//! | 72     | 4    | `f32`     | quality | detection quality in [0, 1] |
//! | 76     | 16   | `[u8; 16]`| tag     | version 2 only: HMAC-SHA256(key, bytes 0..76), first 16 bytes |
//!
//! With a key configured only version 2 with a good tag is accepted; without one, version 2
//! is refused (`Unverifiable`): a tag that cannot be checked must not look checked.
//!
//! A valid axis must be finite; an invalid axis may hold anything (NaN included) and decodes
//! as `0.0`, so no NaN ever leaves this module.

use super::auth::{AuthKey, TAG_LEN};
use super::{AXIS_NAMES, Observation};
use thiserror::Error;

/// Size in bytes of a version-1 datagram (and of the signed part of a version-2 one).
pub const DATAGRAM_LEN: usize = 76;
/// Size in bytes of a version-2 (authenticated) datagram.
pub const SIGNED_LEN: usize = DATAGRAM_LEN + TAG_LEN;
/// The four magic bytes that open every datagram.
pub const MAGIC: [u8; 4] = *b"ISOB";
/// The unauthenticated datagram version.
pub const VERSION: u16 = 1;
/// The authenticated datagram version.
pub const VERSION_SIGNED: u16 = 2;

const OFF_VERSION: usize = 4;
const OFF_VALID: usize = 6;
const OFF_RESERVED: usize = 7;
const OFF_SEQ: usize = 8;
const OFF_T: usize = 16;
const OFF_POSE: usize = 24;
const OFF_QUALITY: usize = 72;

/// Why a datagram was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum DatagramError {
    #[error(
        "datagram is {len} bytes, expected {DATAGRAM_LEN} (version 1) or {SIGNED_LEN} (version 2)"
    )]
    WrongSize { len: usize },
    #[error("bad magic {found:02x?} at offset 0, expected \"ISOB\"")]
    BadMagic { found: [u8; 4] },
    #[error("unsupported datagram version {found} at offset 4 for a {len}-byte datagram")]
    BadVersion { found: u16, len: usize },
    #[error("version-1 datagram without a tag, but vision.hmac_key_file is configured")]
    Unauthenticated,
    #[error("version-2 datagram whose HMAC tag does not match the key")]
    BadTag,
    #[error("version-2 datagram, but no vision.hmac_key_file is configured to check its tag")]
    Unverifiable,
    #[error(
        "reserved bits set: valid byte 0x{valid:02x} (offset 6, bits 6-7 must be 0), reserved byte 0x{reserved:02x} (offset 7)"
    )]
    ReservedBits { valid: u8, reserved: u8 },
    #[error("axis `{axis}` is marked valid but its value is not finite")]
    NotFinite { axis: &'static str },
    #[error("quality {quality} at offset 72 is not within [0, 1]")]
    BadQuality { quality: f32 },
}

/// Encode an observation as version 1. Invalid axes are written as stored in `obs.pose`.
pub fn encode(obs: &Observation) -> [u8; DATAGRAM_LEN] {
    encode_version(obs, VERSION)
}

/// Encode an observation as version 2, tagged with `key`.
pub fn encode_signed(obs: &Observation, key: &AuthKey) -> [u8; SIGNED_LEN] {
    let body = encode_version(obs, VERSION_SIGNED);
    let mut b = [0u8; SIGNED_LEN];
    b[..DATAGRAM_LEN].copy_from_slice(&body);
    b[DATAGRAM_LEN..].copy_from_slice(&key.tag(&body));
    b
}

fn encode_version(obs: &Observation, version: u16) -> [u8; DATAGRAM_LEN] {
    let mut b = [0u8; DATAGRAM_LEN];
    b[..4].copy_from_slice(&MAGIC);
    b[OFF_VERSION..OFF_VERSION + 2].copy_from_slice(&version.to_le_bytes());
    b[OFF_VALID] = obs.valid;
    b[OFF_SEQ..OFF_SEQ + 8].copy_from_slice(&obs.seq.to_le_bytes());
    b[OFF_T..OFF_T + 8].copy_from_slice(&obs.t_ns.to_le_bytes());
    for (i, v) in obs.pose.iter().enumerate() {
        let o = OFF_POSE + 8 * i;
        b[o..o + 8].copy_from_slice(&v.to_le_bytes());
    }
    b[OFF_QUALITY..OFF_QUALITY + 4].copy_from_slice(&obs.quality.to_le_bytes());
    b
}

fn u64_at(b: &[u8], o: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[o..o + 8]);
    u64::from_le_bytes(a)
}

/// Decode and check an unauthenticated datagram (no key configured).
pub fn decode(b: &[u8]) -> Result<Observation, DatagramError> {
    decode_with(b, None)
}

/// Decode and check a datagram. With `key`, only a version-2 datagram whose tag matches is
/// accepted; without, only version 1. The tag is checked before any field is read.
pub fn decode_with(b: &[u8], key: Option<&AuthKey>) -> Result<Observation, DatagramError> {
    if b.len() != DATAGRAM_LEN && b.len() != SIGNED_LEN {
        return Err(DatagramError::WrongSize { len: b.len() });
    }
    let found = [b[0], b[1], b[2], b[3]];
    if found != MAGIC {
        return Err(DatagramError::BadMagic { found });
    }
    let version = u16::from_le_bytes([b[OFF_VERSION], b[OFF_VERSION + 1]]);
    let expected = if b.len() == DATAGRAM_LEN {
        VERSION
    } else {
        VERSION_SIGNED
    };
    if version != expected {
        return Err(DatagramError::BadVersion {
            found: version,
            len: b.len(),
        });
    }
    match (version == VERSION_SIGNED, key) {
        (false, Some(_)) => return Err(DatagramError::Unauthenticated),
        (true, None) => return Err(DatagramError::Unverifiable),
        (true, Some(k)) if !k.verify(&b[..DATAGRAM_LEN], &b[DATAGRAM_LEN..]) => {
            return Err(DatagramError::BadTag);
        }
        _ => {}
    }
    let b = &b[..DATAGRAM_LEN];
    let valid = b[OFF_VALID];
    let reserved = b[OFF_RESERVED];
    if valid & !super::ALL_AXES_VALID != 0 || reserved != 0 {
        return Err(DatagramError::ReservedBits { valid, reserved });
    }
    let mut pose = [0.0; 6];
    for (i, p) in pose.iter_mut().enumerate() {
        if valid & (1 << i) == 0 {
            continue;
        }
        let v = f64::from_bits(u64_at(b, OFF_POSE + 8 * i));
        if !v.is_finite() {
            return Err(DatagramError::NotFinite {
                axis: AXIS_NAMES[i],
            });
        }
        *p = v;
    }
    let quality = f32::from_le_bytes([
        b[OFF_QUALITY],
        b[OFF_QUALITY + 1],
        b[OFF_QUALITY + 2],
        b[OFF_QUALITY + 3],
    ]);
    if !(0.0..=1.0).contains(&quality) {
        return Err(DatagramError::BadQuality { quality });
    }
    Ok(Observation {
        seq: u64_at(b, OFF_SEQ),
        t_ns: u64_at(b, OFF_T),
        pose,
        valid,
        quality,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Observation {
        Observation {
            seq: 0x0102_0304_0506_0708,
            t_ns: 1_234_567_890_123,
            pose: [0.001, -0.002, 0.025, 0.01, -0.02, 0.03],
            valid: 0b0011_1111,
            quality: 0.75,
        }
    }

    #[test]
    fn round_trip_is_exact() {
        let o = sample();
        assert_eq!(decode(&encode(&o)), Ok(o));
    }

    #[test]
    fn layout_matches_the_table() {
        let b = encode(&sample());
        assert_eq!(&b[0..4], b"ISOB");
        assert_eq!(&b[4..6], &[1, 0]);
        assert_eq!(b[6], 0x3f);
        assert_eq!(b[7], 0);
        assert_eq!(&b[8..16], &[8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(&b[16..24], &1_234_567_890_123u64.to_le_bytes());
        assert_eq!(&b[40..48], &0.025f64.to_le_bytes());
        assert_eq!(&b[72..76], &0.75f32.to_le_bytes());
    }

    #[test]
    fn wrong_size_is_rejected() {
        let b = encode(&sample());
        assert_eq!(decode(&b[..75]), Err(DatagramError::WrongSize { len: 75 }));
        let mut long = [0u8; 77];
        long[..76].copy_from_slice(&b);
        assert_eq!(decode(&long), Err(DatagramError::WrongSize { len: 77 }));
        assert_eq!(decode(&[]), Err(DatagramError::WrongSize { len: 0 }));
    }

    #[test]
    fn bad_magic_is_rejected() {
        let mut b = encode(&sample());
        b[0] = b'X';
        assert_eq!(decode(&b), Err(DatagramError::BadMagic { found: *b"XSOB" }));
    }

    #[test]
    fn bad_version_is_rejected() {
        let mut b = encode(&sample());
        b[4] = 2;
        assert_eq!(
            decode(&b),
            Err(DatagramError::BadVersion { found: 2, len: 76 })
        );
        let mut s = encode_signed(&sample(), &key());
        s[4] = 1;
        assert_eq!(
            decode_with(&s, Some(&key())),
            Err(DatagramError::BadVersion { found: 1, len: 92 })
        );
    }

    fn key() -> AuthKey {
        AuthKey::new(&[7u8; 32]).unwrap()
    }

    #[test]
    fn signed_round_trip_and_layout() {
        let o = sample();
        let s = encode_signed(&o, &key());
        assert_eq!(&s[4..6], &[2, 0]);
        assert_eq!(&s[8..76], &encode(&o)[8..76]);
        assert_eq!(&s[76..], &key().tag(&s[..76]));
        assert_eq!(decode_with(&s, Some(&key())), Ok(o));
    }

    #[test]
    fn authentication_policy() {
        let o = sample();
        let k = key();
        // Key configured: version 1 is refused, as is any tag or body change.
        assert_eq!(
            decode_with(&encode(&o), Some(&k)),
            Err(DatagramError::Unauthenticated)
        );
        for i in [8, 24, 75, 76, 91] {
            let mut s = encode_signed(&o, &k);
            s[i] ^= 0x01;
            assert_eq!(
                decode_with(&s, Some(&k)),
                Err(DatagramError::BadTag),
                "byte {i}"
            );
        }
        let other = AuthKey::new(&[8u8; 32]).unwrap();
        assert_eq!(
            decode_with(&encode_signed(&o, &other), Some(&k)),
            Err(DatagramError::BadTag)
        );
        // No key: version 2 cannot be verified and is refused.
        assert_eq!(
            decode(&encode_signed(&o, &k)),
            Err(DatagramError::Unverifiable)
        );
    }

    #[test]
    fn a_signed_datagram_still_passes_the_field_checks() {
        let mut o = sample();
        o.pose[1] = f64::NAN;
        assert_eq!(
            decode_with(&encode_signed(&o, &key()), Some(&key())),
            Err(DatagramError::NotFinite { axis: "y" })
        );
    }

    #[test]
    fn reserved_bits_are_rejected() {
        let mut b = encode(&sample());
        b[6] = 0x7f;
        assert_eq!(
            decode(&b),
            Err(DatagramError::ReservedBits {
                valid: 0x7f,
                reserved: 0
            })
        );
        let mut b = encode(&sample());
        b[7] = 1;
        assert_eq!(
            decode(&b),
            Err(DatagramError::ReservedBits {
                valid: 0x3f,
                reserved: 1
            })
        );
    }

    #[test]
    fn non_finite_valid_axis_is_rejected_with_its_name() {
        let mut o = sample();
        o.pose[4] = f64::NAN;
        assert_eq!(
            decode(&encode(&o)),
            Err(DatagramError::NotFinite { axis: "pitch" })
        );
        o.pose[4] = 0.0;
        o.pose[0] = f64::INFINITY;
        assert_eq!(
            decode(&encode(&o)),
            Err(DatagramError::NotFinite { axis: "x" })
        );
    }

    #[test]
    fn invalid_axis_may_be_nan_and_decodes_as_zero() {
        let mut o = sample();
        o.valid = 0b0011_1011;
        o.pose[2] = f64::NAN;
        let d = decode(&encode(&o)).expect("invalid axis is ignored");
        assert_eq!(d.pose[2], 0.0);
        assert!(!d.is_valid(2));
        assert_eq!(d.pose[0], o.pose[0]);
    }

    #[test]
    fn bad_quality_is_rejected() {
        for q in [1.5f32, -0.1, f32::NAN] {
            let mut o = sample();
            o.quality = q;
            assert!(matches!(
                decode(&encode(&o)),
                Err(DatagramError::BadQuality { .. })
            ));
        }
    }
}
