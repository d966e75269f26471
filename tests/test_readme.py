"""The README's library example runs as written and shows the documented behaviour."""

import contextlib
import io
import pathlib
import re


def test_readme_example_runs():
    text = (pathlib.Path(__file__).parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 1
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(blocks[0], "README.md", "exec"), {"__name__": "readme"})
    lines = out.getvalue().strip().splitlines()
    assert len(lines) == 4  # iteration 0 and K = 3 iterations
    sizes = [eval(line.split(" ", 1)[1].split("]")[0] + "]") for line in lines]
    assert sizes[0] == [80] * 8
    assert all(b[i] - a[i] <= 100 for a, b in zip(sizes, sizes[1:]) for i in range(8))
