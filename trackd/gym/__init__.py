"""trackd's simulator as Gymnasium environments (docs/gym.md); needs the ``gym`` extra.

Importing this package registers

- ``trackd/Delivery-v0``: random courses at the evaluations' default difficulty (0.5), a new one
  per episode, the course and the sensor noise from the episode's seed, as ``trackd sim eval``;
- ``trackd/DeliveryHard-v0``: the same at difficulty 1.0, the hardest of ``make reproduce-hard``;
- ``trackd/PaperDemo-v0``: the paper's demonstration course, the sensor noise from the seed.

``gymnasium.make("trackd.gym:trackd/Delivery-v0")`` imports it first. Nothing the daemon runs
imports this package: Gymnasium stays off the robot.
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError as exc:
    raise ModuleNotFoundError("trackd.gym needs Gymnasium: pip install 'trackd[gym]'", name=exc.name) from None

from trackd.gym.env import DEFAULT_REWARDS, DeliveryEnv

ENTRY_POINT = "trackd.gym.env:DeliveryEnv"

#: id -> the environment's keyword arguments.
ENVIRONMENTS: dict[str, dict[str, object]] = {
    "trackd/Delivery-v0": {"course": "random"},
    "trackd/DeliveryHard-v0": {"course": "random", "difficulty": 1.0},
    "trackd/PaperDemo-v0": {"course": "paper-demo"},
}

for _id, _kwargs in ENVIRONMENTS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=ENTRY_POINT, kwargs=dict(_kwargs))

__all__ = ["DEFAULT_REWARDS", "ENVIRONMENTS", "DeliveryEnv"]
