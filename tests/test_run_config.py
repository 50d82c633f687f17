"""The launcher's one resolved config: written as TOML, read back equal, and all its children get."""

import argparse

from common.config import dump_config, load_config
from deploy.commands.launch import add_arguments
from deploy.launch import child_argvs, plan_launch


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(list(argv))


def test_dumped_config_reads_back_equal(tmp_path):
    cfg = load_config(None, {"link.drop_prob": 0.2, "security.keys": "k", "bus.connect": ["tcp/127.0.0.1:7447"],
                             "scenario.stages": [{"duration_s": 2.5, "L_d_m": 1.2, "alpha_d_rad": -0.3}],
                             "estimator.oracle_seed": 4, "runtime.clock": "lockstep"})
    path = tmp_path / "c.toml"
    path.write_text(dump_config(cfg))
    assert load_config(path) == cfg


def test_children_get_the_resolved_config_file_and_the_args_stay_as_given(tmp_path):
    args = _args("--robots", "3", "--estimator", "oracle", "--drop", "0.3", "--lockstep", "--insecure",
                 "--set", "cbf.margin_m=0.07", "--camera-seed", "5", "--out", str(tmp_path))
    before = vars(args).copy()
    plan = plan_launch(args)
    assert vars(args) == before
    assert plan.cfg.link.drop_prob == 0.3 and plan.cfg.cbf.margin_m == 0.07 and plan.cfg.runtime.clock == "lockstep"
    argvs = child_argvs(plan, tmp_path / "config.toml")
    assert set(argvs) == {"sim", "robot/0", "robot/1", "robot/2"}
    for argv in argvs.values():
        assert "--set" not in argv and argv[argv.index("--config") + 1] == str(tmp_path / "config.toml")
        assert argv[argv.index("--run") + 1] == plan.cfg.bus.run
    assert argvs["sim"][argvs["sim"].index("--camera-seed") + 1] == "5"
