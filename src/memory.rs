//! Process-wide allocator settings.

/// Keeps freed large buffers in the process instead of giving them back to the system.
///
/// glibc serves blocks above its mmap threshold (dynamic, from 128 KiB) with mmap and gives
/// freed memory at the top of the heap back to the system above its trim threshold, so work that
/// allocates and frees the same large buffers over and over pays page faults and page zeroing
/// each time. burn's flex backend allocates a fresh buffer for the output of every tensor
/// operation and frees its inputs' buffers soon after (perf of `train --stage ae`: 15-20 % of
/// the time in the kernel's fault path; with this, 452 to 616 parts/s on the 2-core VM); the
/// Kinect model allocates about 19 MB of per-frame buffers for each view it simulates (noisy
/// `generate`: the kernel's share of the time 0.7-1.2 s to 0.46 s of system time on the real
/// objects' 24 samples). Memory is kept, not grown: the peak is what it was.
pub fn keep_freed_buffers() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes glibc's allocator parameters (under its own lock); calling
    // it again with the same values changes nothing.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
    }
}
