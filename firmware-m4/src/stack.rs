//! The peak stack of an image, by painting: the free RAM between the
//! statics and the live stack is filled with a pattern at start, and the
//! lowest overwritten word at the end is the deepest the stack (interrupt
//! handlers included) went.

/// The pattern the free stack is painted with.
const PAINT: u32 = 0xC0FF_EE55;
/// Left unpainted below the live frame (the painting function's own).
const MARGIN: usize = 256;

extern "C" {
    /// End of the statics (cortex-m-rt): the stack may grow down to here.
    static mut __sheap: u32;
    /// Initial stack pointer (cortex-m-rt): the top of RAM.
    static _stack_start: u32;
}

/// The painted range and the top of the stack.
pub struct Painted {
    bottom: usize,
    top: usize,
    stack_top: usize,
}

/// Paints the free stack below the current frame.
pub fn paint() -> Painted {
    let bottom = core::ptr::addr_of_mut!(__sheap) as usize;
    let stack_top = core::ptr::addr_of!(_stack_start) as usize;
    let top = (cortex_m::register::msp::read() as usize).saturating_sub(MARGIN);
    let mut p = bottom;
    while p < top {
        // SAFETY: [bottom, top) is RAM below the live stack and above the statics.
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
    Painted {
        bottom,
        top,
        stack_top,
    }
}

impl Painted {
    /// The deepest the stack went since [`paint`], bytes.
    pub fn peak_bytes(&self) -> usize {
        let mut p = self.bottom;
        // SAFETY: the same RAM `paint` wrote.
        while p < self.top && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
            p += 4;
        }
        self.stack_top - p
    }
}
