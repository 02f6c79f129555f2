"""
The launcher's ``--eval-max-episode-steps N`` (default 10_000): the zoo's evaluation envs without a time limit of
their own stop an episode after N steps (:mod:`sb3_course.common.eval_bound`), in ``train`` (the ``EvalCallback``
of ``ExperimentManager.create_callbacks`` and ``-optimize``'s trials, both through
``ExperimentManager.create_envs(eval_env=True)``), ``enjoy`` and ``record-video`` (``rl_zoo3.utils.create_test_env``),
and ``compare``, which passes the option on to train. The training envs are left alone. N is also the bound of our
callbacks built by the zoo from a yml entry (their ``eval_max_episode_steps=None``).
"""

from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from typing import Any

from sb3_course.common.eval_bound import (
    DEFAULT_EVAL_MAX_EPISODE_STEPS,
    bounded_env_factory,
    check_eval_max_episode_steps,
    eval_max_episode_steps_default,
)
from sb3_course.launcher.errors import pop_option, usage_error
from sb3_course.launcher.zoo import patched

OPTION = "--eval-max-episode-steps"


def pop_eval_max_episode_steps(prog: str, argv: list[str]) -> tuple[int, list[str]]:
    """
    Remove ``--eval-max-episode-steps N`` / ``--eval-max-episode-steps=N`` (the last one wins) from the arguments.

    :param prog: program name of the one-line error
    :param argv: the command's arguments
    :return: N (the default when absent) and the other arguments
    """
    if argv and argv[-1] == OPTION:
        usage_error(prog, f"argument {OPTION}: expected one integer N >= 1")
    value, rest = pop_option(argv, (OPTION,))
    if value is None:
        return DEFAULT_EVAL_MAX_EPISODE_STEPS, rest
    try:
        return check_eval_max_episode_steps(int(value)), rest
    except ValueError:
        usage_error(
            prog, f"argument {OPTION}: expected an integer >= 1 (the most steps of an evaluation episode), got {value!r}"
        )


def _bounded_make_vec_env(make_vec_env: Callable[..., Any], max_episode_steps: int) -> Callable[..., Any]:
    """SB3's ``make_vec_env`` whose envs are bounded beneath their ``Monitor``."""

    def bounded(env_id: Any, *args: Any, **kwargs: Any) -> Any:
        return make_vec_env(bounded_env_factory(env_id, max_episode_steps), *args, **kwargs)

    return bounded


def _bounding_create_envs(original: Callable[..., Any], max_episode_steps: int) -> Callable[..., Any]:
    """``ExperimentManager.create_envs`` with the bound on the eval envs only."""
    import rl_zoo3.exp_manager

    def create_envs(self: Any, n_envs: int, eval_env: bool = False, no_log: bool = False) -> Any:
        if not eval_env:
            return original(self, n_envs, eval_env=eval_env, no_log=no_log)
        bounded = _bounded_make_vec_env(rl_zoo3.exp_manager.make_vec_env, max_episode_steps)
        with patched(rl_zoo3.exp_manager, "make_vec_env", bounded):
            return original(self, n_envs, eval_env=eval_env, no_log=no_log)

    return create_envs


@contextmanager
def bounded_evaluation(prog: str, argv: list[str]) -> Iterator[list[str]]:
    """
    Around a zoo command: its evaluation envs bounded (see the module docstring).

    :param prog: program name of the one-line error for a bad value
    :param argv: the command's arguments
    :return: (as the ``with`` target) the arguments for the zoo, without ``--eval-max-episode-steps``
    """
    import rl_zoo3.utils
    from rl_zoo3.exp_manager import ExperimentManager

    max_episode_steps, argv = pop_eval_max_episode_steps(prog, argv)
    with ExitStack() as stack:
        stack.enter_context(eval_max_episode_steps_default(max_episode_steps))
        create_envs = _bounding_create_envs(ExperimentManager.create_envs, max_episode_steps)
        stack.enter_context(patched(ExperimentManager, "create_envs", create_envs))
        # create_test_env (enjoy, record-video) makes its envs with rl_zoo3.utils' make_vec_env
        make_test_envs = _bounded_make_vec_env(rl_zoo3.utils.make_vec_env, max_episode_steps)
        stack.enter_context(patched(rl_zoo3.utils, "make_vec_env", make_test_envs))
        yield argv
