//! Thread-local scratch buffers, reused from call to call.

/// A thread's reusable buffer of floats.
pub(crate) type Scratch = std::thread::LocalKey<std::cell::RefCell<Vec<f32>>>;

/// Run `f` on `n` floats of this thread's buffer `key`, reused from call to call: a fresh
/// allocation (up to 1.2 MB for a column matrix) comes from `mmap`, and its pages fault in
/// on every call. Zeroed when `zeroed`; otherwise it holds whatever the last call left, for
/// an `f` that writes all of it.
pub(crate) fn with_buffer<T>(
    key: &'static Scratch,
    n: usize,
    zeroed: bool,
    f: impl FnOnce(&mut [f32]) -> T,
) -> T {
    let mut buf = key.with(|s| std::mem::take(&mut *s.borrow_mut()));
    if zeroed {
        buf.clear();
    } else {
        buf.truncate(n);
    }
    buf.resize(n, 0.0);
    let out = f(&mut buf);
    key.with(|s| *s.borrow_mut() = buf);
    out
}

/// [`with_buffer`] on this thread's first buffer (the phase split of a convolution's
/// input, every value finite).
pub(crate) fn with_scratch<T>(n: usize, zeroed: bool, f: impl FnOnce(&mut [f32]) -> T) -> T {
    thread_local! {
        static SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    with_buffer(&SCRATCH, n, zeroed, f)
}

/// [`with_buffer`] on this thread's second buffer, not zeroed: the wide output of a
/// [`WideGemm`], written whole before it is read, while the first holds its input.
pub(crate) fn with_wide_scratch<T>(n: usize, f: impl FnOnce(&mut [f32]) -> T) -> T {
    thread_local! {
        static WIDE: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    with_buffer(&WIDE, n, false, f)
}
