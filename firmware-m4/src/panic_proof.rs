//! The no-panic proof: the panic handler of an image built with
//! `--features panic-proof` calls a symbol nothing defines. If any path to
//! a panic survives optimisation anywhere in the image, the linker must
//! resolve that symbol, and cannot: the image builds only if no panic path
//! is left (CI builds both images this way, `tests/run`).

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    extern "C" {
        fn a_panic_path_survived_in_this_image() -> !;
    }
    // SAFETY: never called in an image that links (that is the proof).
    unsafe { a_panic_path_survived_in_this_image() }
}
