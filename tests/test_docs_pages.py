"""The docs' documents that tests/test_docs.py does not run itself (see RUN_HERE there), run
the same way: every block in order from an empty folder, at the sizes its markers give."""
import pytest

from test_docs import DOCS, RUN_HERE, assert_runs, runnable


@pytest.mark.slow
@pytest.mark.parametrize("doc", [d for d in DOCS if runnable(d) and d not in RUN_HERE])
def test_page_runs(doc, tmp_path):
    assert_runs(doc, str(tmp_path))
