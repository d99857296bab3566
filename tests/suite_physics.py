"""The physics profile of the trainer and batched-trainer tests' jobs (their conftests import it).

What those tests show (one compile, bit-equal candidates, artifacts, resume, actors, kills) does not
depend on the profile, and the ant's, hopper's and walker's fast programs compile in about half the
reference's time (RK4, every geom colliding). The default profile trains end to end in the shared real
run (tests/conftest.py); tests/tasks/test_reference_physics.py pins its settings.
D2C_TEST_PHYSICS=reference runs them under the default profile instead.
"""

import os

TEST_PHYSICS = os.environ.get("D2C_TEST_PHYSICS", "fast")
