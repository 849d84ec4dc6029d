//! The fuzz input as a stream of little-endian numbers; reading past the end gives zeros,
//! so every input is a complete (if short) event sequence.

/// Reads numbers off the front of the input.
pub struct Reader<'a>(pub &'a [u8]);

#[allow(dead_code)] // each target uses the widths it needs
impl Reader<'_> {
    pub fn empty(&self) -> bool {
        self.0.is_empty()
    }
    pub fn u8(&mut self) -> u8 {
        match self.0.split_first() {
            Some((&b, rest)) => {
                self.0 = rest;
                b
            }
            None => 0,
        }
    }
    pub fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }
    pub fn u32(&mut self) -> u32 {
        u32::from_le_bytes([self.u8(), self.u8(), self.u8(), self.u8()])
    }
    pub fn u64(&mut self) -> u64 {
        u64::from(self.u32()) | (u64::from(self.u32()) << 32)
    }
}
