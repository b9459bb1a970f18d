// Background threads yield the CPU to the line: the calibration and assessment threads run at a
// lower scheduling priority than the acquisition thread, so a saturated machine skips
// optimizer time rather than camera frames.
#pragma once

namespace calibd {

// The nice increment of background threads: at nice +10 a thread gets about a tenth of the
// CPU time of a nice 0 thread that competes with it (CFS's weights), and all of it otherwise.
inline constexpr int kBackgroundNiceIncrement = 10;

// Raises the calling thread's nice value by `increment` (Linux: nice is per thread; capped at
// 19). Lowering a priority needs no privilege. Returns false, changing nothing, when the
// kernel refuses (a seccomp filter, a container without the syscall).
bool LowerCurrentThreadPriority(int increment = kBackgroundNiceIncrement);

// The calling thread's nice value (-20..19).
int CurrentThreadNice();

}  // namespace calibd
