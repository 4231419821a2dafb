"""`python -m tests.integration.fake_ur_robot run robot-ur ...`: the CLI with ur_rtde replaced by the
unit tests' fakes (tests/unit/test_ur_adapter.py), so robot-ur joins a real router without a UR."""

import sys

from tests.unit.test_ur_adapter import fake_ur
from upaa.services import cli
from upaa.services.robot import ur

if __name__ == "__main__":
    ur.connect = lambda cfg, *args, **kwargs: fake_ur(cfg)[0]
    sys.exit(cli.main(sys.argv[1:]))
