"""The launcher's one resolved config: written as TOML, read back equal, the run described completely, and
all its children get; each child's own command line names only its role."""

import argparse

from fovguard.common.config import dump_config, load_config
from fovguard.deploy.launch import add_launch_arguments, child_argvs, plan_launch


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_launch_arguments(p)
    return p.parse_args(list(argv))


def test_dumped_config_reads_back_equal(tmp_path):
    cfg = load_config(None, {"link.drop_prob": 0.2, "security.keys": "k", "bus.connect": ["tcp/127.0.0.1:7447"],
                             "scenario.stages": [{"duration_s": 2.5, "L_d_m": 1.2, "alpha_d_rad": -0.3}],
                             "estimator.oracle_seed": 4, "runtime.clock": "lockstep", "run.env": "outdoor",
                             "run.robots": 5, "run.duration_s": 12.5, "run.camera_seed": 3})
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
    assert plan.cfg.run.camera_seed == 5 and plan.cfg.run.estimator == "oracle" and plan.cfg.run.robots == 3
    assert argvs["sim"] == ["sim", "--config", str(tmp_path / "config.toml"), "--run", plan.cfg.bus.run,
                            "--listen", plan.endpoint, "--rerun", str(tmp_path / "parts" / "sim.rrd")]
    assert argvs["robot/2"][-4:] == ["--id", "2", "--rerun", str(tmp_path / "parts" / "robot_2.rrd")]
