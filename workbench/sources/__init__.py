"""Where vehicle motion comes from: validated signals, CSV telemetry, synthetic drives."""

from workbench.sources.motion import (
    CSV_COLUMNS,
    GRAVITY_MPS2,
    MotionSignal,
    read_motion_csv,
    write_motion_csv,
)

__all__ = ["CSV_COLUMNS", "GRAVITY_MPS2", "MotionSignal", "read_motion_csv", "write_motion_csv"]
