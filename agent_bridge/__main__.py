import sys

from agent_bridge.cli import main

# The guard matters: analysis workers (forkserver/spawn) re-import the main module.
if __name__ == "__main__":
    sys.exit(main())
