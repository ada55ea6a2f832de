"""``python -m cosim.bench [WHAT] [--quick]``: :func:`cosim.bench.run_bench` as indented JSON."""

import json
import logging
import sys

from cosim.bench import run_bench

logging.basicConfig(level="INFO", format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
args = [a for a in sys.argv[1:] if a != "--quick"]
print(json.dumps(run_bench(args[0] if args else "all", "--quick" in sys.argv), indent=2))
