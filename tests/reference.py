"""Where the tests find the reference data kept outside the repository.

``JAMJAX_REFERENCE_DIR`` names the folder that holds ``rigidlibrary-datasim/`` (RigidLibrary's
simulated packings and their published counts); the default is the development machines' shared
folder next to the checkout. Tests that need the data are skipped with :data:`SKIP_REASON` when it
is not there.
"""

import os
from pathlib import Path

REFERENCE_DIR = Path(
    os.environ.get("JAMJAX_REFERENCE_DIR", Path(__file__).resolve().parents[2] / "shared" / "reference")
)
DATASIM = REFERENCE_DIR / "rigidlibrary-datasim"
SKIP_REASON = (
    f"reference data not found at {DATASIM}: set JAMJAX_REFERENCE_DIR to the folder that holds rigidlibrary-datasim/"
)
