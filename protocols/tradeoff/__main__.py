"""``python -m protocols.tradeoff _child SCENE OUT OVERRIDES``: one bench run (what :func:`run_one` starts)."""

import json
import sys

from protocols.tradeoff.run import _child

if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "_child":
        _child(sys.argv[2], sys.argv[3], json.loads(sys.argv[4]))
