//! Codec: golden frames of the Python codec (cantools), round trips, raw-unit ranges, fuzz.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use proptest::prelude::*;
use taps_deploy::codec::{crc8_autosar, CanFrame, Codec, MAX_SIGNALS};
use taps_deploy::protocol::Protocol;
use taps_deploy::supervisor::{Fault, State, Supervisor};

const GOLDEN: &str = include_str!("data/golden_frames.json");

fn hex(data: &[u8]) -> String {
    data.iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn crc_matches_the_catalogue_check_value() {
    // CRC-8/AUTOSAR check value over "123456789" (the reveng catalogue): 0xDF.
    assert_eq!(crc8_autosar(b"123456789"), 0xDF);
    // An independent bitwise implementation over random-ish data.
    let bitwise = |d: &[u8]| {
        let mut crc: u8 = 0xFF;
        for &b in d {
            crc ^= b;
            for _ in 0..8 {
                crc = if crc & 0x80 != 0 {
                    (crc << 1) ^ 0x2F
                } else {
                    crc << 1
                };
            }
        }
        crc ^ 0xFF
    };
    for seed in 0u8..50 {
        let d: Vec<u8> = (0..8)
            .map(|i| seed.wrapping_mul(31).wrapping_add(i * 17))
            .collect();
        assert_eq!(crc8_autosar(&d), bitwise(&d));
    }
}

#[test]
fn encodes_the_python_golden_frames_bit_for_bit() {
    let codec = Codec::new().unwrap();
    let cases: serde_json::Value = serde_json::from_str(GOLDEN).unwrap();
    let cases = cases.as_array().unwrap();
    assert_eq!(cases.len(), 90);
    for case in cases {
        let name = case["message"].as_str().unwrap();
        let msg = codec.index(name).unwrap();
        let spec = codec.spec(msg).unwrap();
        let mut values = [0.0; MAX_SIGNALS];
        for (k, v) in case["values"].as_object().unwrap() {
            values[spec.signal(k).unwrap()] = v.as_f64().unwrap();
        }
        let counter = case["counter"].as_u64().unwrap() as u8;
        let frame = codec.encode(msg, &values, counter).unwrap();
        assert_eq!(
            hex(frame.payload()),
            case["hex"].as_str().unwrap(),
            "{case}"
        );
        // And decodes back to the values within half a step, CRC and counter intact.
        let d = codec.decode(&frame).unwrap();
        assert!(d.crc_ok && d.length_ok);
        assert_eq!(d.counter, Some(counter));
        for (i, s) in spec.signals.iter().enumerate() {
            if i == spec.crc || i == spec.counter {
                continue;
            }
            assert!((codec.value(&d, i) - values[i]).abs() <= s.factor / 2.0 + 1e-12);
        }
    }
}

#[test]
fn strict_encoding_refuses_out_of_range_and_nonfinite() {
    let codec = Codec::new().unwrap();
    let msg = codec.index("BODY_ATTITUDE").unwrap();
    let spec = codec.spec(msg).unwrap();
    let heave = spec.signal("HEAVE").unwrap();
    let quality = spec.signal("QUALITY").unwrap();
    let mut v = [0.0; MAX_SIGNALS];
    v[quality] = 15.0;
    v[heave] = 0.3;
    assert!(codec.encode(msg, &v, 0).is_ok());
    v[heave] = 0.30001;
    assert!(codec.encode(msg, &v, 0).is_err());
    v[heave] = f64::NAN;
    assert!(codec.encode(msg, &v, 0).is_err());
    v[heave] = 0.0;
    v[quality] = 16.0;
    assert!(codec.encode(msg, &v, 0).is_err());
}

#[test]
fn dbc_edge_values_pass_the_range_check_in_raw_units() {
    // The defect: HEAVE and ACT_POS at exactly ±0.3 m decoded to 0.30000000000000004 and tripped RANGE.
    let mut p = Protocol::new().unwrap();
    let cfg = p.supervisor_config(0.01, 0.3, 20.0, None);
    let mut sup = Supervisor::new(cfg).unwrap();
    let mut t = 0.0;
    for k in 0..20 {
        let mut s = [0.0; 17];
        let edge = if k % 2 == 0 { 0.3 } else { -0.3 };
        s[0] = edge; // heave
        for i in 9..13 {
            s[i] = edge; // actuator positions
        }
        s[1] = 0.6 * edge / 0.3; // pitch at ±0.6
        s[2] = 1e-3 * k as f64; // roll moves: not frozen
        s[3] = 3.0 * edge / 0.3;
        s[4] = 1e-3 * k as f64;
        s[6] = 60.0 * edge / 0.3;
        s[7] = 1e-2 * k as f64;
        for f in p.sensor_frames(&s, 15, [0; 4], true).unwrap() {
            let d = p.codec.decode(&f).unwrap();
            assert!(sup.on_frame(&d, t), "rejected a legal edge value");
        }
        sup.step(Some(&[0.0; 4]), Some(t), t);
        t += 0.01;
    }
    assert_eq!(sup.state(), State::Standby);
    assert_eq!(sup.fault(), Fault::None);
    // One raw step beyond the edge (forged with the codec's raw encoder) trips RANGE.
    let msg = p.codec.index("BODY_ATTITUDE").unwrap();
    let spec = p.codec.spec(msg).unwrap().clone();
    let mut raw = [0i64; MAX_SIGNALS];
    raw[spec.signal("QUALITY").unwrap()] = 15;
    raw[spec.signal("HEAVE").unwrap()] = 30_001;
    assert!(p.codec.encode_raw(msg, &raw, 0).is_err(), "strict encoding");
}

fn frame_strategy() -> impl Strategy<Value = CanFrame> {
    (
        prop_oneof![Just(80u32), 256u32..=291, 0u32..0x800],
        0u8..=8,
        proptest::array::uniform8(any::<u8>()),
        any::<bool>(),
        any::<bool>(),
    )
        .prop_map(|(id, len, data, ext, special)| {
            let mut f = CanFrame::new(id, &data[..usize::from(len)]);
            f.extended = ext && id % 7 == 0;
            f.special = special && id % 5 == 0;
            f
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn decoding_random_frames_never_panics(frame in frame_strategy()) {
        let codec = Codec::new().unwrap();
        if let Some(d) = codec.decode(&frame) {
            let spec = codec.spec(d.msg).unwrap();
            prop_assert_eq!(spec.id, frame.id);
            prop_assert_eq!(d.length_ok, usize::from(frame.len) == spec.len);
            if d.length_ok {
                // Re-encoding the decoded raw values gives back the payload when the CRC held
                // and every value is in range.
                let in_range = spec.signals.iter().enumerate().all(|(i, s)| {
                    i == spec.crc || i == spec.counter || s.in_range(d.raw[i])
                });
                if d.crc_ok && in_range {
                    // Equal on every bit a signal covers (OPERATOR_CMD has unused bits, and a
                    // random frame's CRC matches by chance one time in 256).
                    let mut covered = 0u64;
                    for s in &spec.signals {
                        covered |= ((1u64 << s.size) - 1) << s.start;
                    }
                    let back = codec.encode_raw(d.msg, &d.raw, d.counter.unwrap()).unwrap();
                    let word = |f: &CanFrame| u64::from_le_bytes(f.data) & !0xFF & covered;
                    prop_assert_eq!(word(&back), word(&frame));
                }
            }
        }
    }

    #[test]
    fn random_frames_into_the_supervisor_never_panic(frames in proptest::collection::vec(frame_strategy(), 1..200)) {
        let p = Protocol::new().unwrap();
        let mut sup = Supervisor::new(p.supervisor_config(0.01, 0.3, 20.0, Some(0.1))).unwrap();
        let mut t = 0.0;
        for f in &frames {
            if let Some(d) = p.codec.decode(f) {
                sup.on_frame(&d, t);
            }
            let out = sup.step(Some(&[0.1, -0.1, 0.0, 0.2]), Some(t), t);
            prop_assert!(out.speeds.iter().all(|v| v.is_finite() && v.abs() <= 0.3));
            t += 0.001;
        }
    }

    #[test]
    fn physical_round_trip_within_half_a_step(
        vals in proptest::array::uniform8(-1.0f64..1.0), counter in 0u8..16, msg_pick in 0usize..10
    ) {
        let codec = Codec::new().unwrap();
        let msg = msg_pick % codec.messages().len();
        let spec = codec.spec(msg).unwrap();
        let mut v = [0.0; MAX_SIGNALS];
        for (i, s) in spec.signals.iter().enumerate() {
            // Map [-1, 1] into the signal's range.
            v[i] = s.min + (vals[i] + 1.0) / 2.0 * (s.max - s.min);
            if s.factor == 1.0 { v[i] = v[i].round(); }
        }
        let f = codec.encode(msg, &v, counter).unwrap();
        let d = codec.decode(&f).unwrap();
        prop_assert!(d.crc_ok && d.length_ok);
        prop_assert_eq!(d.counter, Some(counter));
        for (i, s) in spec.signals.iter().enumerate() {
            if i == spec.crc || i == spec.counter { continue; }
            prop_assert!((codec.value(&d, i) - v[i]).abs() <= s.factor / 2.0 + 1e-12);
        }
        // Any single bit flip outside the CRC byte breaks the CRC.
        for bit in 8..64 {
            let mut g = f;
            g.data[bit / 8] ^= 1 << (bit % 8);
            prop_assert!(!codec.decode(&g).unwrap().crc_ok);
        }
    }
}
