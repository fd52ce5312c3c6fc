"""The restricted unpickler refuses every way a pickle can run code, and nothing runs.

Each malicious pickle would create a marker file (or import a module) if it ran; the tests
assert the load is refused with an UnsafePickleError naming the file and what was refused, and
that the marker does not exist. One control test shows the payloads are live: plain
`pickle.loads` (in a child process) does create the marker.
"""
from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mfpm_ros.model.body_model import ModelFileError, load_body_model
from mfpm_ros.model.safe_pickle import UnsafePickleError, safe_load_pickle, safe_loads


def _text(s: str) -> bytes:
    """BINUNICODE opcode for a str."""
    data = s.encode()
    return b"X" + len(data).to_bytes(4, "little") + data


class _Reduce:
    """An object that pickles as `func(*args)`: the classic `__reduce__` exploit."""

    def __init__(self, func, *args):
        self.func, self.args = func, args

    def __reduce__(self):
        return self.func, self.args


def _touch_command(marker: Path) -> str:
    return f"touch {marker}"


def _python_touch(marker: Path) -> str:
    return f"__import__('pathlib').Path({str(marker)!r}).touch()"


def _write(tmp_path: Path, data: bytes, name: str = "SMPL_NEUTRAL.pkl") -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


def _assert_refused(path: Path, marker: Path, *words: str) -> str:
    with pytest.raises(UnsafePickleError) as info:
        safe_load_pickle(path)
    message = str(info.value)
    assert str(path) in message, message
    for word in words:
        assert word in message, message
    # the model loader refuses it the same way
    with pytest.raises(UnsafePickleError):
        load_body_model(path)
    assert not marker.exists(), "the pickle's payload ran"
    return message


# --- the control: these payloads are live --------------------------------------------------

def test_payload_runs_under_plain_pickle(tmp_path):
    marker = tmp_path / "ran"
    path = _write(tmp_path, pickle.dumps(_Reduce(os.system, _touch_command(marker)), protocol=2))
    code = "import pickle, sys; pickle.loads(open(sys.argv[1], 'rb').read())"
    subprocess.run([sys.executable, "-c", code, str(path)], check=True, timeout=60)
    assert marker.exists()  # plain pickle ran it
    marker.unlink()
    _assert_refused(path, marker, "refused global", "system")


# --- refused globals -------------------------------------------------------------------------

@pytest.mark.parametrize("protocol", [0, 1, 2, 3, 4, 5])
def test_os_system(tmp_path, protocol):
    marker = tmp_path / "ran"
    data = pickle.dumps(_Reduce(os.system, _touch_command(marker)), protocol=protocol)
    _assert_refused(_write(tmp_path, data), marker, "system")


@pytest.mark.parametrize("protocol, name", [(2, "commands.Popen"), (4, "subprocess.Popen")])
def test_subprocess_popen(tmp_path, protocol, name):
    # (protocol 2 writes Python 2's module name for it, `commands`)
    marker = tmp_path / "ran"
    data = pickle.dumps(_Reduce(subprocess.Popen, ["touch", str(marker)]), protocol=protocol)
    _assert_refused(_write(tmp_path, data), marker, f"refused global {name}")


def test_subprocess_check_call_protocol0_text(tmp_path):
    marker = tmp_path / "ran"
    data = f"csubprocess\ncheck_call\n((lp0\nS'touch'\naS'{marker}'\natR.".encode()
    _assert_refused(_write(tmp_path, data), marker, "subprocess.check_call")


@pytest.mark.parametrize("func", [eval, exec])
def test_builtins_eval_exec(tmp_path, func):
    marker = tmp_path / "ran"
    data = pickle.dumps(_Reduce(func, _python_touch(marker)), protocol=2)
    _assert_refused(_write(tmp_path, data), marker, f"refused global __builtin__.{func.__name__}")


def test_builtins_import_and_getattr_chain(tmp_path):
    """getattr(__import__('os'), 'system')('touch marker'), written opcode by opcode."""
    marker = tmp_path / "ran"
    data = (b"\x80\x04"
            b"\x8c\x08builtins\x8c\x07getattr\x93"          # STACK_GLOBAL builtins.getattr
            b"\x8c\x08builtins\x8c\n__import__\x93"
            + _text("os") + b"\x85R"                        # __import__('os')
            + _text("system") + b"\x86R"                    # getattr(os, 'system')
            + _text(_touch_command(marker)) + b"\x85R.")    # (...)('touch marker')
    _assert_refused(_write(tmp_path, data), marker, "builtins.getattr")


def test_refused_module_is_never_imported(tmp_path):
    """find_class refuses before importing: `this` (prints on import) stays unimported."""
    sys.modules.pop("this", None)
    data = b"\x80\x02cthis\ns\n."
    _assert_refused(_write(tmp_path, data), tmp_path / "never", "refused global this.s")
    assert "this" not in sys.modules


def test_numpy_function_that_is_not_admitted(tmp_path):
    """Admitted modules do not admit all their names: numpy.load could unpickle another file."""
    marker = tmp_path / "ran"
    data = b"\x80\x02cnumpy\nload\n" + _text(str(marker)) + b"\x85R."
    _assert_refused(_write(tmp_path, data), marker, "refused global numpy.load")


# --- nested tricks: the payload hides inside otherwise valid model data ----------------------

def test_payload_nested_in_model_arrays(tmp_path):
    marker = tmp_path / "ran"
    data = {
        "v_template": np.zeros((10, 3)),
        "pose_training_info": {"note": [1, 2, _Reduce(os.system, _touch_command(marker))]},
    }
    message = _assert_refused(_write(tmp_path, pickle.dumps(data, protocol=2)), marker, "system")
    assert "posix.system" in message or "os.system" in message


def test_payload_inside_chumpy_state(tmp_path):
    """A `chumpy.ch.Ch` whose state dict carries a payload."""
    marker = tmp_path / "ran"
    payload = pickle.dumps(_Reduce(os.system, _touch_command(marker)), protocol=2)[2:-1]
    data = (b"\x80\x02}(" + _text("v_template")
            + b"cchumpy.ch\nCh\n)\x81}(" + _text("x") + payload + b"ub" + b"u.")
    _assert_refused(_write(tmp_path, data), marker, "system")


def test_admitted_class_called_as_function(tmp_path):
    """REDUCE may call only the admitted functions, not an admitted class such as ndarray."""
    data = b"\x80\x02cnumpy\nndarray\nK\x03\x85R."
    _assert_refused(_write(tmp_path, data), tmp_path / "never", "refused call", "ndarray")


def test_state_written_onto_a_class(tmp_path):
    """BUILD on the stand-in class itself (to plant a __setstate__) is refused."""
    data = (b"\x80\x02cchumpy.ch\nCh\n"
            b"}(" + _text("x") + b"K\x01u"
            b"}(" + _text("__setstate__") + b"c__builtin__\nset\nu\x86b.")
    _assert_refused(_write(tmp_path, data), tmp_path / "never", "refused state update")


def test_newobj_of_non_stand_in(tmp_path):
    """NEWOBJ may create only the stand-in records, not e.g. a set via cls.__new__."""
    data = b"\x80\x02c__builtin__\nobject\n)\x81."
    _assert_refused(_write(tmp_path, data), tmp_path / "never", "refused object creation")


def test_copyreg_reconstructor_with_other_base(tmp_path):
    data = b"\x80\x02ccopy_reg\n_reconstructor\ncchumpy.ch\nCh\nc__builtin__\nset\nN\x87R."
    _assert_refused(_write(tmp_path, data), tmp_path / "never", "_reconstructor")


def test_codecs_encode_only_latin1(tmp_path):
    data = b"\x80\x02c_codecs\nencode\n" + _text("x") + _text("rot13") + b"\x86R."
    _assert_refused(_write(tmp_path, data), tmp_path / "never", "only latin1")


def test_dtype_from_object_and_object_arrays(tmp_path):
    data = b"\x80\x02cnumpy\ndtype\ncnumpy\nndarray\n\x85R."
    _assert_refused(_write(tmp_path, data, "a.pkl"), tmp_path / "never", "dtype spec")
    data = (b"\x80\x02cnumpy.core.multiarray\nscalar\ncnumpy\ndtype\n" + _text("O")
            + b"\x85R" + _text("x") + b"\x86R.")
    _assert_refused(_write(tmp_path, data, "b.pkl"), tmp_path / "never", "object dtype")
    # an object array would carry whatever the pickle builds; model arrays hold numbers
    marker = tmp_path / "ran"
    array = np.array([1, _Reduce(os.system, _touch_command(marker))], dtype=object)
    for protocol in (2, 5):
        _assert_refused(_write(tmp_path, pickle.dumps(array, protocol=protocol), "c.pkl"),
                        marker, "object dtype")
    _assert_refused(_write(tmp_path, pickle.dumps(np.array([1, "a"], dtype=object)), "d.pkl"),
                    marker, "object")


@pytest.mark.parametrize("opcode_stream", [
    b"(ios\nsystem\nS'true'\n.",                 # INST: protocol-0 class instantiation
    b"\x80\x02(cos\nsystem\nS'true'\no.",        # OBJ
    b"\x80\x02Pwhatever\n.",                     # PERSID: persistent_load hook
])
def test_other_calling_opcodes(tmp_path, opcode_stream):
    _assert_refused(_write(tmp_path, opcode_stream), tmp_path / "never", "refused")


# --- what is admitted still works --------------------------------------------------------------

def test_plain_data_round_trips():
    value = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.float64(2.5),
             "c": {1, 2}, "d": frozenset([3]), "e": [None, True, 1.5, "text", b"raw"],
             "f": np.array(["x", "yz"])}
    for protocol in range(0, 6):
        loaded = safe_loads(pickle.dumps(value, protocol=protocol))
        assert np.array_equal(loaded["a"], value["a"]) and loaded["a"].dtype == np.float32
        assert loaded["b"] == 2.5 and loaded["c"] == {1, 2} and loaded["d"] == frozenset([3])
        assert loaded["e"] == value["e"] and list(loaded["f"]) == ["x", "yz"]


def test_unsafe_error_is_a_model_file_error():
    assert issubclass(UnsafePickleError, ModelFileError)
    with pytest.raises(ModelFileError, match="<bytes>"):
        safe_loads(b"\x80\x02cos\nsystem\n.")
