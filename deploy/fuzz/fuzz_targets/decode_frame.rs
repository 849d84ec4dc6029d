//! Arbitrary bytes → a `CanFrame` (any id, any `len` 0..=255 including the invalid
//! 9..=255, any flags) → `Codec::decode`, which is documented as "never panics".
//!
//! Input layout: byte 0 flags (bit 0 extended, bit 1 special, bits 2-3 how the id is
//! chosen: a DBC id / a DBC id xor a small delta / any 11-bit / any 32-bit),
//! then the id bytes, one `len` byte, then up to 8 data bytes (missing ones are zero).
//!
//! Besides "no panic" it checks what `decode` promises: `None` exactly for extended,
//! special and unknown ids; `length_ok` iff the payload is the DBC length; no counter and no
//! CRC verdict on a wrong length; raw values inside their signal's bit range; the counter
//! equal to the counter signal; `crc_ok` equal to `check_crc`; and, for a frame whose raw
//! values are all in the DBC range, encode_raw(decode(f)) decodes back to the same values.
#![no_main]

mod reader;

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use reader::Reader;
use taps_deploy::codec::{CanFrame, Codec, MAX_SIGNALS};

fn codec() -> &'static Codec {
    static C: OnceLock<Codec> = OnceLock::new();
    C.get_or_init(|| match Codec::new() {
        Ok(c) => c,
        Err(e) => panic!("the shipped DBC does not parse: {e}"),
    })
}

fn bit_range(size: u32, signed: bool) -> (i64, i64) {
    if signed {
        (-(1i64 << (size - 1)), (1i64 << (size - 1)) - 1)
    } else {
        (0, (1i64 << size) - 1)
    }
}

fuzz_target!(|bytes: &[u8]| {
    let codec = codec();
    let mut r = Reader(bytes);
    let flags = r.u8();
    let ids: Vec<u32> = codec.messages().iter().map(|m| m.id).collect();
    let id = match (flags >> 2) & 3 {
        0 => ids[usize::from(r.u8()) % ids.len()],
        1 => ids[usize::from(r.u8()) % ids.len()] ^ u32::from(r.u8() & 0x0F),
        2 => u32::from(r.u16() & 0x7FF),
        _ => r.u32(),
    };
    let len = r.u8();
    let mut data = [0u8; 8];
    for d in &mut data {
        *d = r.u8();
    }
    let frame = CanFrame {
        id,
        len,
        data,
        extended: flags & 1 != 0,
        special: flags & 2 != 0,
    };

    let got = codec.decode(&frame);
    let known = codec.index_of_id(id);
    let Some(d) = got else {
        assert!(
            frame.extended || frame.special || known.is_none(),
            "decode refused a standard data frame of a DBC id: {frame:?}"
        );
        return;
    };
    assert!(
        !frame.extended && !frame.special,
        "decoded a special/extended frame"
    );
    assert_eq!(Some(d.msg), known, "wrong message for id {id:#x}");
    let spec = codec
        .spec(d.msg)
        .expect("decoded message index is in the codec");
    assert_eq!(spec.id, id);
    let payload = frame.payload();
    assert!(payload.len() <= 8);
    assert_eq!(
        d.length_ok,
        payload.len() == spec.len,
        "length_ok for len {len}"
    );
    if !d.length_ok {
        assert_eq!(
            d.counter, None,
            "a counter from a frame of the wrong length"
        );
        assert!(!d.crc_ok, "crc_ok on a frame of the wrong length");
        assert_eq!(d.raw, [0; MAX_SIGNALS]);
        return;
    }
    for (i, s) in spec.signals.iter().enumerate() {
        let (lo, hi) = bit_range(s.size, s.signed);
        assert!(
            (lo..=hi).contains(&d.raw[i]),
            "{}: raw {} outside its {}-bit range",
            s.name,
            d.raw[i],
            s.size
        );
        assert!(
            codec.value(&d, i).is_finite(),
            "{}: non-finite value",
            s.name
        );
    }
    for i in spec.signals.len()..MAX_SIGNALS {
        assert_eq!(d.raw[i], 0, "raw entry {i} past the message's signals");
    }
    let counter = d.counter.expect("a counter on a frame of the DBC length");
    assert!(counter < 16);
    assert_eq!(i64::from(counter), d.raw[spec.counter]);
    assert_eq!(d.crc_ok, codec.check_crc(d.msg, payload));

    // Round trip through the strict encoder when every value is in its DBC range.
    let in_range = spec
        .signals
        .iter()
        .enumerate()
        .all(|(i, s)| i == spec.crc || i == spec.counter || s.in_range(d.raw[i]));
    if in_range {
        let f2 = codec
            .encode_raw(d.msg, &d.raw, counter)
            .expect("encode_raw refused in-range raw values");
        let d2 = codec.decode(&f2).expect("an encoded frame decodes");
        assert!(
            d2.length_ok && d2.crc_ok,
            "an encoded frame fails its own CRC"
        );
        assert_eq!(d2.counter, Some(counter));
        for i in 0..spec.signals.len() {
            if i != spec.crc {
                assert_eq!(
                    d2.raw[i], d.raw[i],
                    "signal {} changed in the round trip",
                    i
                );
            }
        }
        if d.crc_ok {
            // A frame with a valid CRC re-encodes to itself when it uses no bit outside
            // its signals (the DBC's messages leave some bits unused).
            let mut used = 0u64;
            for s in &spec.signals {
                used |= ((1u64 << s.size) - 1) << s.start;
            }
            let w = u64::from_le_bytes(frame.data);
            if w & !used == 0 {
                assert_eq!(
                    f2.payload(),
                    payload,
                    "valid frame did not re-encode to itself"
                );
            }
        }
    }
});
