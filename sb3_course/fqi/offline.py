"""FQI's fully offline ``learn()``: the env never steps, and one timestep is one gradient step on the dataset."""

from typing import TYPE_CHECKING

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_course.fqi import collection

if TYPE_CHECKING:
    from sb3_course.fqi.fqi import FQI


def learn_offline(
    model: "FQI",
    total_timesteps: int,
    callback: MaybeCallback,
    log_interval: int,
    tb_log_name: str,
    reset_num_timesteps: bool,
    progress_bar: bool,
) -> None:
    """Iterations of ``gradient_steps`` steps follow one another until ``total_timesteps`` gradient steps."""
    if model.dataset is None:
        raise ValueError("This offline model was trained on a ReplayBuffer object, which is not saved: "
                         "load it with FQI.load(path, dataset=buffer) to train it again")  # fmt: skip
    # a loaded model gets its dataset back only when it trains again
    if model.replay_buffer.size() <= 1:
        model.replay_buffer = collection.load_offline_dataset(model)
    model._restore_random_state(reset_num_timesteps)
    total_timesteps, callback = BaseAlgorithm._setup_learn(  # OffPolicyAlgorithm's marks the last transition done
        model, total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
    )
    callback.on_training_start(locals(), globals())
    iteration, continue_training = 0, True
    while continue_training and model.num_timesteps < total_timesteps:
        model._update_current_progress_remaining(model.num_timesteps, total_timesteps)
        # one fitted Q-iteration of S steps (fewer at the end of the budget), the callback after each step
        steps = min(model.gradient_steps, total_timesteps - model.num_timesteps)
        continue_training = model.train(steps, model.batch_size, n_iterations=1, callback=callback)
        iteration += 1
        if log_interval is not None and iteration % log_interval == 0:
            model.logger.record("time/iterations", iteration, exclude="tensorboard")
            model.logger.dump(step=model.num_timesteps)
    callback.on_training_end()
