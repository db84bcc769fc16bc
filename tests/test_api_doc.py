"""docs/api.md runs as written, block by block, in one namespace."""

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "api.md"


def test_the_documented_session_runs():
    ns: dict = {}
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) >= 5
    for code in blocks:
        exec(compile(code, str(DOC), "exec"), ns)  # noqa: S102 - the documentation is the test
    assert ns["both"]["mujoco"].plant == "mujoco" and not ns["bad"].success
