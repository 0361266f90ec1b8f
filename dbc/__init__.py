"""The DBC files shipped with swing-hil (data only)."""

from pathlib import Path

DBC_DIR = Path(__file__).resolve().parent
DEFAULT_DBC = DBC_DIR / "excavator_swing.dbc"
