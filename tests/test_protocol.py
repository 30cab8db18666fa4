"""The frozen protocol (`docs/protocol.md`) and the script that draws its objects agree: the twelve specs the
protocol lists are exactly what `scripts/validity_objects.py` draws from its seed, so a change to the families or
the draw cannot silently change the dataset the protocol judges."""

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("validity_objects", ROOT / "scripts" / "validity_objects.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_protocol_lists_the_objects_the_script_draws(tmp_path):
    text = (ROOT / "docs" / "protocol.md").read_text()
    drawn_section = text[text.index("## The drawn objects"):]
    listed = re.search(r"```text\n(.*?)\n```", drawn_section, re.S).group(1).splitlines()
    drawn = [spec.replace(f"{tmp_path.resolve()}/", "DIR/") for spec in _script().specs(tmp_path)]
    assert drawn == listed and len(drawn) == 12
    assert str(_script().SEED) in text.replace(",", "").replace("_", "")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["jar_0.obj", "vase_0.obj"]
