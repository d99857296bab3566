"""S ± std and the near-untrained rule where people read them (the CLI table, the report), and the report's
video block (markdown thumbnail linked to the mp4, HTML embedding the mp4)."""

from __future__ import annotations

import numpy as np
import pytest

from services.orchestrator.reports.document import (
    Report,
    Section,
    Video,
    render_html,
    render_markdown,
    write_report,
)
from shared.scoring import S_DEFINITION, near_untrained


@pytest.mark.parametrize("s, std, untrained, expected", [
    (120.0, 10.0, 100.0, False),   # 20 above the untrained policy, std 10: trained beyond noise
    (105.0, 10.0, 100.0, True),    # within one std
    (110.0, 10.0, 100.0, True),    # exactly one std: still noise
    (90.0, 5.0, 100.0, True),      # worse than untrained
    (101.0, None, 100.0, False),   # no spread recorded: any gain counts
    (None, 1.0, 100.0, None), (100.0, 1.0, None, None), (float("nan"), 1.0, 1.0, None),
])
def test_near_untrained_is_s_minus_untrained_within_one_std(s, std, untrained, expected):
    assert near_untrained(s, std, untrained) is expected


def test_the_cli_table_shows_s_pm_std_the_untrained_s_and_warns_about_the_best():
    from services.orchestrator.engine.engine import RunOutcome
    from services.orchestrator.engine.records import CandidateRecord, CandidateState
    from services.orchestrator.engine.spec import RunSpec
    from services.orchestrator.run_outputs import archive_table

    def candidate(i: int, s: float, std: float, untrained: float) -> CandidateRecord:
        return CandidateRecord(candidate_id=f"run-x-r1-d{i}-w0", round=1, design_index=i, reward_index=0,
                               params=[0.1] * 6, state=CandidateState.SUCCEEDED, s=s, s_3d=s,
                               metrics={"score_std": std, "score_untrained": untrained})

    best, other = candidate(0, 12.0, 4.0, 9.2), candidate(1, 8.0, 0.5, 2.0)
    outcome = RunOutcome.model_construct(run_id="run-x", spec=RunSpec(task="swimmer", rounds=1, designs=2),
                                         archive=[best, other], best=best)
    text = archive_table(outcome)
    lines = text.splitlines()
    assert "S ± std" in lines[0] and "untrained" in lines[0]
    assert "12.0 ± 4.0" in lines[1] and "9.2" in lines[1] and lines[1].endswith("succeeded  ≈ untrained")
    assert "8.0 ± 0.5" in lines[2] and lines[2].endswith("succeeded")
    assert ("warning: the best S (12.0) is within one standard deviation of its untrained policy's (9.2): training "
            "did not help beyond noise") in text
    assert " ".join(text.split()).endswith(" ".join(S_DEFINITION.split()))


def _clip() -> tuple[bytes, bytes]:
    import tempfile
    from pathlib import Path

    from shared.video import encode_thumbnail, write_mp4

    frames = np.zeros((3, 32, 48, 3), np.uint8)
    frames[1, :, :24] = 255
    with tempfile.TemporaryDirectory() as tmp:
        mp4 = write_mp4(frames, 10.0, Path(tmp) / "c.mp4").read_bytes()
    return mp4, encode_thumbnail(frames, 10.0, width=24)


def test_a_video_block_is_embedded_in_html_and_linked_from_markdown(tmp_path):
    mp4, webp = _clip()
    report = Report(title="t", footer=S_DEFINITION,
                    sections=[Section("Best design", [Video("best_episode", mp4, webp, "The best <episode>", 48, 32)])])
    html, md = render_html(report), render_markdown(report)
    assert '<video src="data:video/mp4;base64,' in html and 'width="48" height="32"' in html
    assert "The best &lt;episode&gt;" in html and 'id="score-definition"' in html
    assert "[![The best &lt;episode&gt;](videos/best_episode.webp)](videos/best_episode.mp4)" in md
    assert md.rstrip().endswith(S_DEFINITION.replace("_", "\\_").replace("*", "\\*"))
    paths = write_report(report, tmp_path)
    assert paths["video:best_episode"].read_bytes() == mp4 and paths["thumbnail:best_episode"].read_bytes() == webp
    with pytest.raises(ValueError, match="is not an mp4"):
        Video("x", b"not a video", webp, "", 1, 1)
    with pytest.raises(ValueError, match="repeated: best_episode"):
        render_html(Report(title="t", sections=[Section("a", [Video("best_episode", mp4, webp, "", 48, 32)] * 2)]))
