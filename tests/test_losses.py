"""losses: the central and factorised minibatch losses on stored transitions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from carryjax.learn import buffer, config, losses, runspec, train

EASY = config.apply_overrides(
    config.TrainConfig(schedule="easy"), ["easy.episodes=20", "dqn.capacity=2000"]
)


@pytest.mark.parametrize("learner", ["iql", "vdn"])
def test_factored_td_loss__joint_action_splits_into_robot_one_then_robot_two(learner):
    cfg = config.apply_overrides(EASY, [f"dqn.learner={learner}"])
    trainer = train.make_train(cfg)
    spec = runspec.make_spec(cfg)
    params = trainer.init(jax.random.PRNGKey(0), spec).params
    cells = jnp.asarray(spec.start[0])[None]
    batch = buffer.to_transition(
        cells, jnp.array([5 * 1 + 3]), jnp.array([2.0]), cells, jnp.array([False])
    )
    env_params = runspec.stage_env(spec, jnp.int32(0))
    loss = lambda p: losses.factored_td_loss(
        learner, trainer.network, trainer.network, p, params, batch, env_params
    )
    bias_grad = np.asarray(jax.grad(loss)(params)["params"]["Dense_2"]["bias"])
    assert set(np.flatnonzero(bias_grad)) == {1, 5 + 3}  # robot 1 moved 1, robot 2 moved 3
