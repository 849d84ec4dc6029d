//! Arbitrary bytes as what a socketcand server sends → the socketcand parser of `bus.rs`.
//!
//! `SocketcandBus` needs a TCP socket, so this target drives its two public pieces as
//! `parse_pending` does: `next_body` splits the byte stream at `<` … `>`, then UTF-8 check,
//! trim, `parse_frame_line`. It also feeds the whole input (when UTF-8) and every text line
//! to the parser directly.
//!
//! Checks (what `parse_frame_line` promises): no panic; a parsed frame has at most 8 data
//! bytes, a 29-bit id, `extended` iff the id had more than 3 hex digits, no `special`; a
//! standard id fits in 3 hex digits; and the frame, written back as a socketcand
//! `frame ID SEC.USEC HEX` body, parses to the same frame.
#![no_main]

use libfuzzer_sys::fuzz_target;
use taps_deploy::bus::{next_body, parse_frame_line};
use taps_deploy::codec::CanFrame;

fn check(body: &str) {
    let Ok(Some(f)) = parse_frame_line(body) else {
        return;
    };
    let f: CanFrame = f;
    assert!(f.len <= 8, "{} data bytes from {body:?}", f.len);
    assert!(
        f.id <= 0x1FFF_FFFF,
        "id {:#x} beyond 29 bits from {body:?}",
        f.id
    );
    assert!(!f.special);
    let id_s = body.split_ascii_whitespace().nth(1).unwrap_or("");
    assert_eq!(f.extended, id_s.len() > 3, "extended flag for id {id_s:?}");
    if !f.extended {
        assert!(f.id <= 0xFFF);
    }
    assert!(
        f.data[usize::from(f.len)..].iter().all(|&b| b == 0),
        "bytes past len"
    );
    // Written back the way a socketcand server writes a frame, it parses to the same frame.
    let hex: String = f.payload().iter().map(|b| format!("{b:02X}")).collect();
    let id_txt = if f.extended {
        format!("{:08X}", f.id)
    } else {
        format!("{:03X}", f.id)
    };
    let again = format!("frame {id_txt} 1234.567890 {hex}");
    assert_eq!(
        parse_frame_line(&again),
        Ok(Some(f)),
        "round trip of {body:?} via {again:?}"
    );
}

fuzz_target!(|bytes: &[u8]| {
    // The bracket framing of SocketcandBus::parse_pending.
    let mut used = 0;
    while let Some((body, n)) = next_body(&bytes[used..]) {
        assert!(n > body.len() + 1 && used + n <= bytes.len());
        used += n;
        if let Ok(text) = std::str::from_utf8(body) {
            check(text.trim());
        }
    }
    if let Ok(text) = std::str::from_utf8(bytes) {
        check(text);
        for line in text.lines() {
            check(line.trim());
        }
    }
});
