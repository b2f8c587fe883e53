"""The `rebartie train` command with a few steps; its checkpoint loads as a sampler."""

import json

import pytest

from rebartie.pose_sampler import load_sampler
from rebartie.shared.cli import main


def test_train_command_writes_a_loadable_checkpoint(tmp_path, capsys):
    out = tmp_path / "node"
    code = main(["train", "--model", "node", "--demos", "1", "--steps", "1", "--out", str(out),
                 "--quiet"])  # fmt: skip
    assert code == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["checkpoint"] == str(out) and summary["step"] == 1
    sampler = load_sampler("node", checkpoint=out)
    assert sampler.config.train.demos == 1 and sampler.config.train.steps == 1


def test_plan_and_eval_are_registered():
    from rebartie.shared.cli import build_parser

    parser = build_parser()
    help_text = parser.format_help()
    assert "train" in help_text and "plan" in help_text
    args = parser.parse_args(["eval", "poses", "--suite", "test-2", "--count", "1"])
    assert args.count == 1 and callable(args.func)


def test_torch_threads_come_from_the_environment(monkeypatch):
    from pydantic import ValidationError

    from rebartie.pose_sampler.node import PoseSamplerSettings

    monkeypatch.setenv("REBARTIE_TORCH_THREADS", "1")
    assert PoseSamplerSettings().torch_threads == 1
    with pytest.raises(ValidationError, match="torch_threads"):
        PoseSamplerSettings(torch_threads=0)
