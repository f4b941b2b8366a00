//! How the process's allocator treats the image-sized buffers of every capture.
//!
//! Each capture decodes two images into fresh buffers of about 5 MB (`f32` grey levels) and
//! frees them when it is done. By default glibc's malloc maps such blocks from the kernel and
//! unmaps them on free, or trims its heap, so every capture faults in some three thousand new
//! pages; on a virtual machine that cost as much as decoding the pair (a PNG pair of the
//! Mitsuba samples: 28 ms with it, 15 ms without, `cargo bench --bench pipeline`). With
//! [`keep_freed_memory`] the blocks come from the heap and stay there for the next capture:
//! the price is that a process keeps, per thread that decoded, the memory of its largest
//! captures (some tens of MB) instead of returning it between captures.

/// Serves blocks up to 32 MiB from the heap and keeps up to 512 MiB of freed memory at its
/// top, on Linux with glibc (elsewhere nothing changes). Called first thing by `main` and by
/// the benchmarks, before any thread is started.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const MMAP_THRESHOLD: libc::c_int = 32 << 20; // glibc's largest on 64-bit targets
        const TRIM_THRESHOLD: libc::c_int = 512 << 20;
        // SAFETY: `mallopt` takes two integers and has no preconditions on memory or on the
        // caller: it only changes tunables of glibc's allocator, under the allocator's own
        // lock, and rejects values it does not accept (returning 0, ignored here: the
        // defaults then stay, which is correct, only slower). No Rust value is touched.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
            libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD);
        }
    }
}
