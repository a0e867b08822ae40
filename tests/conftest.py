import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import glob
import shutil

import pytest

from fxh_data.prepare.pipeline import PrepareOptions, prepare
from fxh_data.prepare.synth import SynthOptions, synth

# A tiny corpus that still has every feature: three subjects in three faces archives, templates in
# faces/ and rigid_scans/, BIWI's gaps (F3 e02, e03), audio longer than the scan, shuffled frames.
TINY = SynthOptions(subjects=("F1", "F3", "M4"), sentences=(1, 2, 39, 41, 42, 43, 79), seconds=0.3)


@pytest.fixture(scope="session")
def tiny_corpus(tmp_path_factory) -> str:
    out = str(tmp_path_factory.mktemp("corpus"))
    synth(out, TINY, progress=False)
    return out


def corpus_archives(folder: str) -> list[str]:
    return sorted(glob.glob(os.path.join(folder, "*.tgz")))


@pytest.fixture(scope="session")
def prepared(tiny_corpus, tmp_path_factory) -> str:
    out = str(tmp_path_factory.mktemp("prepared") / "ds")
    prepare(corpus_archives(tiny_corpus), out, PrepareOptions(progress=False, shard_bytes=3_000_000))
    return out


@pytest.fixture
def prepared_copy(prepared, tmp_path) -> str:
    """A private copy to damage."""
    dst = str(tmp_path / "ds")
    shutil.copytree(prepared, dst)
    return dst
