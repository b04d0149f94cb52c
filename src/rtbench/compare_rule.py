"""compare-runs' defaults and exit codes, apart from rtbench.compare_runs (pandas) so that the
command line's help can show them without importing it."""

THRESHOLD = 1.05
ALPHA = 0.05

EXIT_CODES = {
    0: "no cell of B is slower than A",
    1: "B is slower than A: at least one cell, or one backend's cells together, significant and beyond the threshold",
    2: "bad input (a missing run, no common cell, a bad option): one line on stderr",
    3: "no cell slower, but B's whole run shifted slower beyond the threshold and the commits differ: "
       "the machine or a change every cell shares (rerun A beside B to tell)",
}
