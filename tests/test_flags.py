"""One source per flag (spec/flags.py): `train`'s parser, its recorded command line and the BCConfig /
PPOConfig values it fills all come from TrainOptions; `quant-aware`'s options are QATConfig's fields."""

from __future__ import annotations

import dataclasses
import shlex

from swarmform.cli import build_parser
from swarmform.spec.flags import KEY, config_values
from swarmform.trainer.options import TrainOptions

FULL = ("train --n 4 --shapes triangular,circular --out runs/x --stage bc --resume --bc-iterations 0 "
        "--ppo-iterations 3 --envs 8 --horizon 20 --eval-episodes 2 --threads 2 --radio random --init m.pt "
        "--random-shapes 0.25 --switch --safety on --lr 0.0005 --beta-warmup 0").split()


def _parse(argv):
    return build_parser().parse_args(argv)


def test_the_recorded_train_command_reproduces_the_run():
    from swarmform.trainer.commands import train_command

    for argv in (FULL, ["train", "--n", "4", "--out", "o"]):
        args = _parse(argv)
        line = train_command(args)
        assert line.startswith("swarmform train --n 4 ")
        assert vars(_parse(shlex.split(line)[1:])) == vars(args), line
    assert train_command(_parse(["train", "--n", "4", "--out", "o"])) == \
        "swarmform train --n 4 --shapes all --out o --stage all"


def test_every_train_option_that_fills_a_config_names_one_of_its_fields():
    from swarmform.trainer.dagger import BCConfig
    from swarmform.trainer.mappo import PPOConfig

    configs = {"bc": BCConfig, "ppo": PPOConfig}
    for f in dataclasses.fields(TrainOptions):
        for config, name in f.metadata[KEY]["sets"].items():
            assert name in {g.name for g in dataclasses.fields(configs[config])}, (f.name, config, name)
    args = _parse(FULL)
    bc = BCConfig(**config_values(args, TrainOptions, "bc"))
    ppo = PPOConfig(**config_values(args, TrainOptions, "ppo"))
    assert (bc.iterations, bc.envs, bc.safety, bc.switch, bc.radio) == (0, 8, True, True, "random")
    assert (bc.lr, bc.beta_warmup, bc.random_shapes, bc.init) == (0.0005, 0, 0.25, "m.pt")
    assert (ppo.iterations, ppo.envs, ppo.horizon, ppo.eval_episodes) == (3, 8, 20, 2)
    unset = _parse(["train", "--n", "4", "--out", "o"])
    assert config_values(unset, TrainOptions, "bc") == {} == config_values(unset, TrainOptions, "ppo")


def test_quant_aware_has_one_option_per_config_field():
    from swarmform.export.options import QATConfig

    args = _parse(["quant-aware", "--out", "q"])
    for f in dataclasses.fields(QATConfig):
        assert getattr(args, f.name) == f.default, f.name
    assert _parse(["quant-aware", "--out", "q", "--no-held-out", "--envs", "4"]).held_out is False


def test_target_choices_are_the_toolchains_lists():
    from swarmform.toolchain.flash import BOARDS
    from swarmform.toolchain.targets import BUILD_TARGETS, LIB_TARGETS, TARGETS

    assert set(LIB_TARGETS) <= set(TARGETS) and set(BOARDS) <= set(TARGETS)
    from swarmform.cli_doc import subcommand_parsers

    export = subcommand_parsers(build_parser())["export"]
    assert next(a.choices for a in export._actions if a.dest == "target") == list(TARGETS)
    with_build = ["firmware", "build", "--policy", "p", "--out", "o", "--target"]
    assert all(_parse([*with_build, t]).target == t for t in BUILD_TARGETS)
