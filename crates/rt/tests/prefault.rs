//! The prefaulted telemetry ring is resident when it is returned; the plain one is not. Its
//! own test binary: the process's resident set is the measurement, nothing else may run.

use selfsense_rt::ring::{telemetry_ring, telemetry_ring_prefaulted};

/// Resident set of this process, KiB (Linux: /proc/self/statm, in pages).
fn rss_kib() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap();
    let pages: u64 = statm.split_whitespace().nth(1).unwrap().parse().unwrap();
    pages * 4
}

#[test]
fn a_prefaulted_ring_is_resident_and_empty_and_a_plain_one_is_not_resident() {
    // 64 MiB of 64-byte frames: far above the test harness's own noise.
    const FRAMES: usize = 1 << 20;
    type Frame = [u64; 8];
    let before = rss_kib();
    let (mut tx, mut rx) = telemetry_ring::<Frame>(FRAMES);
    let plain = rss_kib() - before;
    let before = rss_kib();
    let (mut ptx, mut prx) = telemetry_ring_prefaulted::<Frame>(FRAMES, [0; 8]);
    let prefaulted = rss_kib() - before;
    assert!(
        plain < 8 * 1024,
        "the plain ring took {plain} KiB at creation"
    );
    assert!(
        prefaulted >= 60 * 1024,
        "the prefaulted ring is only {prefaulted} KiB resident (64 MiB expected)"
    );
    // Empty, full capacity, and it carries frames and drop counts like the plain ring.
    assert_eq!(ptx.slots(), FRAMES);
    assert!(prx.pop().is_none());
    assert_eq!(ptx.total_dropped(), 0);
    ptx.push([7; 8]).unwrap();
    assert_eq!(prx.pop(), Some([7; 8]));
    tx.push([1; 8]).unwrap();
    assert_eq!(rx.pop(), Some([1; 8]));
}
