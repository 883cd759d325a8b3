"""The simulated world is the bottom of the stack's twin: it may not import the deploy stage."""

from pathlib import Path

import cfkit.sim


def test_the_simulated_world_does_not_import_the_deploy_stage():
    # The onboard twin takes the deployed cores through `cfkit.sim.onboard.OnboardCores`; the command passes them.
    for path in sorted(Path(cfkit.sim.__file__).parent.glob("*.py")):
        assert "cfkit.deploy" not in path.read_text(), path.name
