"""services.local.folder: which config changes a resumed run accepts."""

from __future__ import annotations

import json
from dataclasses import asdict

import pytest

from services.builder import agent_config
from services.local.folder import RunFolderError, check_resumable
from services.run_spec import LocalConfig
from vtt.config import to_dict


def _saved(folder, cfg, agent, **agent_changes):
    saved = {"local": asdict(cfg), "agent": {**to_dict(agent), **agent_changes}}
    (folder / "config.json").write_text(json.dumps(saved))


def test_a_run_resumes_in_the_other_precision_but_not_with_another_agent(tmp_path):
    cfg = LocalConfig(task="reach", preset="tiny")
    agent = agent_config("tiny", "vtt", "reach", bf16=False)
    _saved(tmp_path, cfg, agent, bf16=True)  # started on a host with bf16 units
    check_resumable(cfg, agent, tmp_path)
    _saved(tmp_path, cfg, agent, seq_len=agent.seq_len + 1)
    with pytest.raises(RunFolderError, match=r"agent seq_len=9 \(now 8\)"):
        check_resumable(cfg, agent, tmp_path)
