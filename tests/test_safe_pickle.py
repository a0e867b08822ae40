"""The restricted unpickler (fxh_data/io/safe_pickle.py): plain data only, and no unrestricted
pickle load anywhere in the code."""

import glob
import os
import pickle
import shutil

import numpy as np
import pytest

from fxh_data.errors import InputError
from fxh_data.io.safe_pickle import load_restricted


# --- untrusted pickles --------------------------------------------------------------------------
class _Payload:
    def __reduce__(self):
        return (os.system, ("touch /tmp/fxh-pickle-pwned",))


def test_restricted_unpickler_admits_plain_data_only(tmp_path):
    plain = {"F1": np.arange(12, dtype=np.float64).reshape(4, 3), "meta": [1, 2.5, "x", (3, None)]}
    for protocol in (2, 4, 5):
        got = load_restricted(pickle.dumps(plain, protocol=protocol), "templates.pkl")
        np.testing.assert_array_equal(got["F1"], plain["F1"])
        assert got["meta"] == plain["meta"]
    for evil in (_Payload(), {"ok": np.zeros(3), "bad": _Payload()}, [shutil.rmtree]):
        with pytest.raises(InputError) as e:
            load_restricted(pickle.dumps(evil), "templates.pkl")
        assert "refused global" in str(e.value) and str(e.value).startswith("templates.pkl: ")
    assert not os.path.exists("/tmp/fxh-pickle-pwned")


def test_no_unrestricted_pickle_load_in_the_code():
    root = os.path.dirname(os.path.dirname(__file__))
    for folder in ("fxh_data", "model", "cli"):
        for path in glob.glob(os.path.join(root, folder, "**", "*.py"), recursive=True):
            text = open(path).read()
            assert "pickle.load(" not in text and "pickle.loads(" not in text, path
            assert "allow_pickle=True" not in text, path
            for line in text.splitlines():
                if "torch.load(" in line:
                    assert "weights_only=True" in line, (path, line)
