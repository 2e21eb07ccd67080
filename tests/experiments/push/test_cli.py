"""nn2mip.experiments.push.cli: the command line: every option reaches the config."""



from nn2mip.experiments.push.cli import config_from_args, parser
from nn2mip.experiments.push.compare import fingerprint
from nn2mip.experiments.push.config import Config


def test_command_line_options_reach_the_config():
    args = parser().parse_args([
        "--horizon", "3", "--time-limit", "2", "--warm-time", "0.4", "--hidden", "256,256,256",
        "--schedule", "36,24,18", "--transitions", "100000", "--extend-data", "base.npz", "--batch-size", "256",
        "--max-push", "60", "--region-quantile", "0.8", "--planner-options", '{"mppi": {"noise": 0.1}, "cem": {"elites": 9}}'])
    cfg = config_from_args(args)
    assert (cfg.horizon, cfg.time_limit, cfg.hidden, cfg.schedule) == (3, 2.0, (256, 256, 256), (36, 24, 18))
    assert (cfg.transitions, cfg.extend_data, cfg.batch_size) == (100000, "base.npz", 256)
    assert (cfg.region_max_push, cfg.region_quantile) == (60.0, 0.8)
    # merged into the tuned options, not replacing them; the MIP keeps its warm-start planner
    assert cfg.planner_options["mppi"] == {"noise": 0.1, "temperature": 0.01, "samples": 1000}
    assert cfg.planner_options["mip"] == {"warm_planner": "mppi", "warm_time": 0.4}
    assert cfg.planner_options["cem"] == {"elites": 9}
    default = config_from_args(parser().parse_args([]))
    assert default == Config()  # no option given: the committed protocol, unchanged
    # a new option changes the resume fingerprint only when set (old logs still resume)
    assert "region_max_push" not in fingerprint(default, 24, ("mip",), True)
    assert fingerprint(cfg, 24, ("mip",), True)["region_max_push"] == 60.0
