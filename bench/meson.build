# benchmarks: programs that print ratios; built, never run by meson test
