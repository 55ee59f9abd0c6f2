"""Pickle bytes parsed into plain literals, never unpickled (private).

PyTables unpickles any node attribute that looks like a pickle, and pandas stores the column
names of its "table" stores that way (a pickled list of strings, protocol 0).  The HDF5 readers
(:mod:`hopperflow.io._hdf5`) need those names, so :func:`literal_pickle` walks a pickle's opcodes
with :mod:`pickletools` and rebuilds only literals (str, bytes, numbers, None, booleans, lists,
tuples, dicts, sets).  Any opcode that would import a name or call something (``GLOBAL``,
``STACK_GLOBAL``, ``REDUCE``, ``BUILD``, ``INST``, ``OBJ``, ``NEWOBJ``, ``EXT*``, ``PERSID``, ...)
raises :class:`PickledValue`; bytes that are not a well-formed pickle raise :class:`_NotPickle`.
Nothing here imports :mod:`pickle`.
"""
from __future__ import annotations

import pickletools

__all__ = ["PickledValue", "literal_pickle"]


class PickledValue(Exception):
    """A pickle that holds more than literals (it would import or call something)."""


class _NotPickle(Exception):
    """Bytes that are not a well-formed pickle (plain text that happens to end in '.')."""


_MARK = object()
_CONST = {"NONE": None, "NEWTRUE": True, "NEWFALSE": False}
_SCALAR = {"INT", "BININT", "BININT1", "BININT2", "LONG", "LONG1", "LONG4", "FLOAT", "BINFLOAT",
           "STRING", "BINSTRING", "SHORT_BINSTRING", "UNICODE", "BINUNICODE", "SHORT_BINUNICODE",
           "BINUNICODE8", "BINBYTES", "SHORT_BINBYTES", "BINBYTES8"}
_MAX_OPS = 200_000


def literal_pickle(data: bytes):
    """The literal a pickle holds, rebuilt from its opcodes without unpickling.

    Only str, bytes, int, float, bool, None, lists, tuples, dicts and sets are rebuilt.

    Raises
    ------
    PickledValue
        The pickle would import a name or call something (the message says what).
    _NotPickle
        ``data`` is not a well-formed pickle.

    Examples
    --------
    The bytes below are what ``pickle.dumps`` writes for a list of two names (protocol 0, as
    PyTables stores pandas' column names), for ``{"a": (1, 2.5, None)}`` and for the function
    ``print`` (protocol 2); nothing here imports :mod:`pickle`:

    >>> literal_pickle(b"(lp0\\nVx\\np1\\naVy\\np2\\na.")
    ['x', 'y']
    >>> literal_pickle(b"\\x80\\x02}q\\x00X\\x01\\x00\\x00\\x00aq\\x01K\\x01G@\\x04\\x00\\x00\\x00\\x00\\x00\\x00N\\x87q\\x02s.")
    {'a': (1, 2.5, None)}
    >>> literal_pickle(b"\\x80\\x02c__builtin__\\nprint\\nq\\x00.")
    Traceback (most recent call last):
    ...
    hopperflow.io._pickle.PickledValue: it would import __builtin__.print
    """
    stack: list = []
    memo: dict = {}

    def pop_mark() -> list:
        for i in range(len(stack) - 1, -1, -1):
            if stack[i] is _MARK:
                items = stack[i + 1:]
                del stack[i:]
                return items
        raise _NotPickle("no MARK")

    def top():
        if not stack or stack[-1] is _MARK:
            raise _NotPickle("stack underflow")
        return stack[-1]

    def pop():
        v = top()
        stack.pop()
        return v

    try:
        ops = pickletools.genops(data)
        for n, (op, arg, _pos) in enumerate(ops):
            if n > _MAX_OPS:
                raise _NotPickle("too long")
            name = op.name
            if name in ("PROTO", "FRAME"):
                continue
            if name == "STOP":
                break
            if name in _CONST:
                stack.append(_CONST[name])
            elif name in _SCALAR:
                stack.append(arg)
            elif name == "MARK":
                stack.append(_MARK)
            elif name == "POP":
                if stack and stack[-1] is _MARK:
                    stack.pop()
                else:
                    pop()
            elif name == "POP_MARK":
                pop_mark()
            elif name == "DUP":
                stack.append(top())
            elif name == "EMPTY_LIST":
                stack.append([])
            elif name == "LIST":
                stack.append(pop_mark())
            elif name == "APPEND":
                v = pop()
                lst = top()
                if not isinstance(lst, list):
                    raise _NotPickle("APPEND to a non-list")
                lst.append(v)
            elif name == "APPENDS":
                items = pop_mark()
                lst = top()
                if not isinstance(lst, list):
                    raise _NotPickle("APPENDS to a non-list")
                lst.extend(items)
            elif name == "EMPTY_TUPLE":
                stack.append(())
            elif name == "TUPLE":
                stack.append(tuple(pop_mark()))
            elif name in ("TUPLE1", "TUPLE2", "TUPLE3"):
                k = int(name[-1])
                if len(stack) < k or any(v is _MARK for v in stack[-k:]):
                    raise _NotPickle("stack underflow")
                items = tuple(stack[-k:])
                del stack[-k:]
                stack.append(items)
            elif name == "EMPTY_DICT":
                stack.append({})
            elif name == "DICT":
                items = pop_mark()
                if len(items) % 2:
                    raise _NotPickle("odd DICT")
                stack.append(dict(zip(items[::2], items[1::2])))
            elif name == "SETITEM":
                v = pop()
                k = pop()
                d = top()
                if not isinstance(d, dict):
                    raise _NotPickle("SETITEM on a non-dict")
                d[k] = v
            elif name == "SETITEMS":
                items = pop_mark()
                d = top()
                if not isinstance(d, dict) or len(items) % 2:
                    raise _NotPickle("bad SETITEMS")
                d.update(zip(items[::2], items[1::2]))
            elif name == "EMPTY_SET":
                stack.append(set())
            elif name == "ADDITEMS":
                items = pop_mark()
                s = top()
                if not isinstance(s, set):
                    raise _NotPickle("ADDITEMS to a non-set")
                s.update(items)
            elif name == "FROZENSET":
                stack.append(frozenset(pop_mark()))
            elif name in ("PUT", "BINPUT", "LONG_BINPUT"):
                memo[arg] = top()
            elif name == "MEMOIZE":
                memo[len(memo)] = top()
            elif name in ("GET", "BINGET", "LONG_BINGET"):
                if arg not in memo:
                    raise _NotPickle("GET of an unknown memo")
                stack.append(memo[arg])
            elif name in ("GLOBAL", "INST"):
                raise PickledValue(f"it would import {_short(str(arg).replace(' ', '.'))}")
            elif name == "STACK_GLOBAL":
                mod, attr = (stack[-2], stack[-1]) if len(stack) >= 2 else ("?", "?")
                raise PickledValue(f"it would import {_short(f'{mod}.{attr}')}")
            else:  # REDUCE, BUILD, OBJ, NEWOBJ(_EX), EXT1/2/4, PERSID, BINPERSID, buffers
                raise PickledValue(f"it holds a Python object (pickle opcode {name})")
        else:
            raise _NotPickle("no STOP")
    except (PickledValue, _NotPickle):
        raise
    except (ValueError, TypeError, KeyError, IndexError, OverflowError, UnicodeDecodeError, EOFError) as exc:
        raise _NotPickle(str(exc)) from None
    if len(stack) != 1 or stack[0] is _MARK:
        raise _NotPickle("not one value")
    return stack[0]


def _short(text: str, n: int = 60) -> str:
    text = "".join(ch if ch.isprintable() else "?" for ch in text)
    return text if len(text) <= n else text[: n - 3] + "..."


def _looks_pickled(raw: bytes) -> bool:
    # PyTables unpickles every bytes attribute that ends in '.'; binary pickles start with PROTO
    return raw.endswith(b".") or raw.startswith(b"\x80")
