"""Declarative field specs: one table per message drives both decoding and JSON Schema export.

Every JSON message in :mod:`schemas` lists its fields as :class:`Field` objects. The same list
validates untrusted input in :func:`decode_fields` and produces the JSON Schema in
:func:`json_schema_for`, so the published schema and the decoder cannot drift apart.

Rules kept here:
- untrusted input never reaches ``assert``; every failure is one :class:`SchemaError` naming the
  field (``sentences[2].start``);
- numbers must be finite (JSON has no NaN, but Python's parser accepts it);
- strings and arrays have upper bounds, because a payload is attacker-controlled.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from schemas.errors import SchemaError
from schemas.topics import ID_PATTERN, MAX_ID_BYTES, validate_id

Kind = Literal["string", "number", "integer", "boolean", "array", "object", "id", "const"]

#: Longest free-text string accepted in any message (bytes of UTF-8 are bounded by the payload
#: limit of the transport; this bounds what we keep in memory per field).
MAX_TEXT_CHARS = 4096
#: Longest list accepted where no tighter bound is given.
MAX_ARRAY_ITEMS = 100_000


@dataclass(frozen=True)
class Field:
    """One JSON member of a message.

    Attributes:
        name: the JSON key.
        kind: JSON type, or ``id`` (a topic-safe identifier) or ``const`` (fixed value).
        doc: human description, with units.
        required: whether the key must be present.
        nullable: whether ``null`` is accepted.
        minimum / maximum: inclusive numeric bounds.
        max_items / max_length: size bounds for arrays and strings.
        items: element spec for arrays.
        enum: allowed string values.
        const: the fixed value for ``const``.
        sub: for ``object`` kinds, a nested field table.
        extra_check: optional check on the decoded value; raise ``ValueError`` to reject it.
    """

    name: str
    kind: Kind
    doc: str = ""
    required: bool = True
    nullable: bool = False
    minimum: float | None = None
    maximum: float | None = None
    max_items: int = MAX_ARRAY_ITEMS
    max_length: int = MAX_TEXT_CHARS
    items: Field | None = None
    enum: tuple[str, ...] | None = None
    const: Any = None
    sub: tuple[Field, ...] | None = None
    min_items: int = 0
    extra_check: Callable[[Any], None] | None = field(default=None, compare=False)


def _where(path: str, name: str) -> str:
    if not path:
        return name
    if name.startswith("["):
        return f"{path}{name}"
    return f"{path}.{name}"


def check_value(spec: Field, value: Any, where: str) -> Any:
    """Validate one value against ``spec`` and return it normalised (ints for integers, etc.)."""
    checked = _check_shape(spec, value, where)
    if spec.extra_check is not None and checked is not None:
        try:
            spec.extra_check(checked)
        except ValueError as exc:
            raise SchemaError(f"{where}: {exc}", field=where) from None
    return checked


def _check_shape(spec: Field, value: Any, where: str) -> Any:
    if value is None:
        if spec.nullable:
            return None
        raise SchemaError(f"{where}: must not be null", field=where)
    kind = spec.kind
    if kind == "const":
        if value != spec.const:
            raise SchemaError(f"{where}: must be {spec.const!r}, got {value!r:.60}", field=where)
        return value
    if kind in ("string", "id"):
        if not isinstance(value, str):
            raise SchemaError(f"{where}: must be a string", field=where)
        if kind == "id":
            try:
                validate_id(value)
            except SchemaError as exc:
                raise SchemaError(f"{where}: {exc.reason}", field=where) from None
        elif len(value) > spec.max_length:
            raise SchemaError(f"{where}: longer than {spec.max_length} characters", field=where)
        if spec.enum is not None and value not in spec.enum:
            raise SchemaError(
                f"{where}: must be one of {', '.join(spec.enum)}; got {value!r:.60}", field=where
            )
        return value
    if kind == "boolean":
        if not isinstance(value, bool):
            raise SchemaError(f"{where}: must be true or false", field=where)
        return value
    if kind in ("number", "integer"):
        # bool is an int subclass in Python; JSON true is not a number.
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise SchemaError(f"{where}: must be a number", field=where)
        if kind == "integer":
            if isinstance(value, float):
                if not value.is_integer():
                    raise SchemaError(f"{where}: must be an integer", field=where)
                value = int(value)
        elif not math.isfinite(value):
            raise SchemaError(f"{where}: must be finite", field=where)
        if spec.minimum is not None and value < spec.minimum:
            raise SchemaError(f"{where}: must be >= {spec.minimum}", field=where)
        if spec.maximum is not None and value > spec.maximum:
            raise SchemaError(f"{where}: must be <= {spec.maximum}", field=where)
        return value if kind == "integer" else float(value)
    if kind == "array":
        if not isinstance(value, list | tuple):
            raise SchemaError(f"{where}: must be an array", field=where)
        if len(value) > spec.max_items:
            raise SchemaError(f"{where}: more than {spec.max_items} items", field=where)
        if len(value) < spec.min_items:
            raise SchemaError(f"{where}: fewer than {spec.min_items} items", field=where)
        if spec.items is None:
            return tuple(value)
        return tuple(check_value(spec.items, item, f"{where}[{i}]") for i, item in enumerate(value))
    if kind == "object":
        if not isinstance(value, Mapping):
            raise SchemaError(f"{where}: must be an object", field=where)
        if spec.sub is None:
            return dict(value)
        return decode_fields(spec.sub, value, where)
    raise AssertionError(f"unknown field kind {kind}")  # a bug in a table, not bad input


def decode_fields(fields: Sequence[Field], obj: Any, path: str = "") -> dict[str, Any]:
    """Validate a JSON object against a field table; unknown keys are ignored (forward compatible).

    Returns:
        the validated values by field name; absent optional fields are left out.

    Raises:
        SchemaError: naming the first field that is missing or invalid.
    """
    if not isinstance(obj, Mapping):
        raise SchemaError(f"{path or 'message'}: must be a JSON object", field=path or None)
    out: dict[str, Any] = {}
    for spec in fields:
        where = _where(path, spec.name)
        if spec.name not in obj:
            if spec.required:
                raise SchemaError(f"{where}: missing", field=where)
            continue
        out[spec.name] = check_value(spec, obj[spec.name], where)
    return out


def json_schema_for(spec: Field) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) fragment for one field."""
    schema: dict[str, Any]
    if spec.kind == "const":
        schema = {"const": spec.const}
    elif spec.kind == "id":
        schema = {
            "type": "string",
            "pattern": ID_PATTERN,
            "minLength": 1,
            "maxLength": MAX_ID_BYTES,
        }
    elif spec.kind == "string":
        schema = {"type": "string", "maxLength": spec.max_length}
        if spec.enum is not None:
            schema["enum"] = list(spec.enum)
    elif spec.kind in ("number", "integer", "boolean"):
        schema = {"type": spec.kind}
        if spec.minimum is not None:
            schema["minimum"] = spec.minimum
        if spec.maximum is not None:
            schema["maximum"] = spec.maximum
    elif spec.kind == "array":
        schema = {"type": "array", "maxItems": spec.max_items}
        if spec.min_items:
            schema["minItems"] = spec.min_items
        if spec.items is not None:
            schema["items"] = json_schema_for(spec.items)
    else:
        schema = object_schema(spec.sub or ())
    if spec.nullable:
        schema = {"anyOf": [schema, {"type": "null"}]}
    if spec.doc:
        schema["description"] = spec.doc
    return schema


def object_schema(fields: Sequence[Field]) -> dict[str, Any]:
    """The JSON Schema of an object with the given field table."""
    return {
        "type": "object",
        "properties": {f.name: json_schema_for(f) for f in fields},
        "required": [f.name for f in fields if f.required],
    }
