"""`python -m tests.integration.fake_ur_robot run robot-ur ...`: the CLI with ur_rtde replaced by the
unit tests' fakes (tests/unit/test_ur_adapter.py), so robot-ur joins a real router without a UR."""

import sys

from services import cli
from services.robot import ur_adapter
from tests.unit.test_ur_adapter import fake_ur

if __name__ == "__main__":
    ur_adapter.connect = lambda cfg, *args, **kwargs: fake_ur(cfg)[0]
    sys.exit(cli.main(sys.argv[1:]))
