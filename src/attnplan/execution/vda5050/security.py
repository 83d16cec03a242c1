"""Who may speak on the VDA 5050 topics: passwords, ACLs and the retained policy of the broker.

The files are Mosquitto's, so that one password file and one ACL serve both ``attnplan
broker`` and Mosquitto:

- a password file holds ``username:hash`` lines; the hash is Mosquitto's ``$7$`` (PBKDF2-HMAC-
  SHA512: ``$7$<iterations>$<base64 salt>$<base64 hash>``, what ``mosquitto_passwd`` writes)
  or its older ``$6$`` (``$6$<base64 salt>$<base64 sha512(password + salt)>``);
- an ACL file holds ``user NAME``, ``topic [read|write|readwrite|deny] TOPIC`` and ``pattern
  [ACCESS] TOPIC`` lines (``%u`` the username, ``%c`` the client id), as Mosquitto's
  ``acl_file``.

Without an ACL file the broker applies :func:`builtin_acl_text`: the master control may write
``order`` and ``instantActions`` of every AGV and read everything; any other user ``u`` may
write only ``{interface}/v2/+/u/{state,connection,visualization,factsheet}`` and read only its
own ``order`` and ``instantActions``.

Retained messages: only ``connection`` and ``factsheet`` may be retained (what VDA 5050 AGVs
retain); a retained order, instant action, state or visualization is refused, so that nothing
left on the broker can start a later mission or cancel its orders (:func:`retain_allowed`).
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import hashlib
import hmac
import os
import secrets
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from ...errors import InputError
from ...files import read_bytes

#: Topics (their last level) that may be retained: VDA 5050 retains an AGV's connection, and
#: AGVs keep their factsheet there too; neither can start a mission or cancel an order.
RETAINABLE = ("connection", "factsheet")
#: What an AGV writes under its own serial number (the built-in ACL).
AGV_WRITES = ("state", "connection", "visualization", "factsheet")
MASTER_WRITES = ("order", "instantActions")
#: Iterations of PBKDF2-HMAC-SHA512 for the hashes :func:`hash_password` writes (Mosquitto's
#: own default is 101; the broker verifies a password once per client and caches success).
DEFAULT_ITERATIONS = 100_000
ACCESSES = ("read", "write", "readwrite", "deny")
#: Bytes of a message's payload, by default, beyond which the broker closes the sender's
#: connection and the clients drop it unparsed: a whole order of about 3,000 nodes fits.
MAX_MESSAGE_SIZE = 1 << 20


def retain_allowed(topic: str) -> bool:
    """Whether a message on ``topic`` may be retained (its last level connection or factsheet).

    >>> retain_allowed("uagv/v2/acme/r1/connection"), retain_allowed("uagv/v2/acme/r1/instantActions")
    (True, False)
    """
    return topic.rsplit("/", 1)[-1] in RETAINABLE


# -- passwords ---------------------------------------------------------------------------------


def hash_password(password: str, *, iterations: int = DEFAULT_ITERATIONS, salt: bytes | None = None) -> str:
    """Mosquitto's ``$7$`` hash of ``password`` (PBKDF2-HMAC-SHA512, a 12-byte random salt).

    >>> verify_password("s3cret", hash_password("s3cret", iterations=1000))
    True
    """
    salt = secrets.token_bytes(12) if salt is None else salt
    digest = hashlib.pbkdf2_hmac("sha512", password.encode(), salt, iterations)
    return f"$7${iterations}${base64.b64encode(salt).decode()}${base64.b64encode(digest).decode()}"


def _parse_hash(encoded: str) -> tuple[str, int, bytes, bytes]:
    """(kind, iterations, salt, digest) of a ``$7$`` or ``$6$`` hash; ValueError says why not."""
    parts = encoded.split("$")
    if len(parts) == 5 and parts[:2] == ["", "7"]:
        kind, count, fields = "7", parts[2], parts[3:]
    elif len(parts) == 4 and parts[:2] == ["", "6"]:
        kind, count, fields = "6", "1", parts[2:]
    else:
        raise ValueError("not a $7$ or $6$ hash (make one with mosquitto_passwd or attnplan broker --add-user)")
    if not count.isdigit() or not 1 <= int(count) <= 10_000_000:
        raise ValueError(f"malformed hash: iterations {count!r}")
    try:
        salt, digest = (base64.b64decode(f, validate=True) for f in fields)
    except binascii.Error:
        raise ValueError("malformed hash: salt or digest is not base64") from None
    if not salt or len(digest) != 64:
        raise ValueError("malformed hash: an empty salt, or a digest that is not SHA-512's 64 bytes")
    return kind, int(count), salt, digest


def verify_password(password: str, encoded: str) -> bool:
    """Whether ``password`` matches a Mosquitto ``$7$`` or ``$6$`` hash (in constant time)."""
    try:
        kind, iterations, salt, digest = _parse_hash(encoded)
        secret = password.encode()
    except ValueError:  # also a password that is no UTF-8 (lone surrogates)
        return False
    if kind == "7":
        computed = hashlib.pbkdf2_hmac("sha512", secret, salt, iterations)
    else:
        computed = hashlib.sha512(secret + salt).digest()
    return hmac.compare_digest(computed, digest)


def load_password_file(path: str | os.PathLike) -> dict[str, str]:
    """username -> hash of a Mosquitto password file; a bad line is an InputError naming it."""
    return _passwords(_read_text(path, "password file"), path)


def _passwords(text: str, path: str | os.PathLike) -> dict[str, str]:
    users: dict[str, str] = {}
    for number, line in _lines(text):
        name, colon, encoded = line.partition(":")
        if not colon or not name:
            raise InputError(f"{path}:{number}: not a 'username:hash' line")
        try:
            _parse_hash(encoded)
        except ValueError as exc:
            raise InputError(f"{path}:{number}: user {name!r}: {exc}") from None
        if name in users:
            raise InputError(f"{path}:{number}: user {name!r} twice")
        users[name] = encoded
    return users


def add_user(path: str | os.PathLike, name: str, password: str, *, iterations: int = DEFAULT_ITERATIONS) -> bool:
    """Set ``name``'s password in the password file at ``path`` (created with mode 0600 if
    absent; written whole through a temporary file). Returns whether the user was new."""
    if not name or ":" in name or any(c.isspace() for c in name) or any(c in name for c in "+#/"):
        raise InputError(f"username {name!r}: no ':', '+', '#', '/' or spaces (it names the AGV's topics)")
    if not password:
        raise InputError(f"user {name!r}: an empty password")
    target = Path(path)
    kept: list[str] = []
    new = True
    if target.exists():
        text = _read_text(target, "password file")
        _passwords(text, target)  # a malformed file is not rewritten
        for line in text.splitlines():
            if line.strip().partition(":")[0] == name and not line.lstrip().startswith("#"):
                new = False
                continue
            kept.append(line)
    kept.append(f"{name}:{hash_password(password, iterations=iterations)}")
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"{path}: folder {folder} does not exist")
    handle, temporary = tempfile.mkstemp(dir=folder, prefix=f".{target.name}.")
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as out:
            out.write("\n".join(kept) + "\n")
        os.chmod(temporary, 0o600)
        os.replace(temporary, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise
    return new


def _read_text(path: str | os.PathLike, what: str) -> str:
    """A user's text file, read as every user file is (files.read_bytes: a regular file, bounded)."""
    try:
        return read_bytes(path, what).decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: the {what} is not UTF-8 text") from None


def _lines(text: str) -> list[tuple[int, str]]:
    """The numbered lines of a text that are not blank or comments."""
    return [(number, line.strip()) for number, line in enumerate(text.splitlines(), 1) if line.strip() and not line.lstrip().startswith("#")]


# -- ACLs --------------------------------------------------------------------------------------


def _check_filter(topic: str) -> str | None:
    """Why ``topic`` is not a valid MQTT topic filter, or None."""
    levels = topic.split("/")
    for k, level in enumerate(levels):
        if "#" in level and (level != "#" or k != len(levels) - 1):
            return f"'#' must be a whole last level in {topic!r}"
        if "+" in level and level != "+":
            return f"'+' must be a whole level in {topic!r}"
    return None


def topic_matches(topic_filter: str, topic: str) -> bool:
    """Whether the concrete ``topic`` matches the MQTT filter (``+`` one level, ``#`` the rest).

    >>> topic_matches("uagv/v2/+/r1/#", "uagv/v2/acme/r1/state"), topic_matches("uagv/v2/+/r1/state", "uagv/v2/acme/r2/state")
    (True, False)
    """
    return filter_covered(topic_filter, topic)  # a concrete topic is a filter without wildcards


def filter_covered(rule: str, subscription: str) -> bool:
    """Whether every topic the ``subscription`` filter matches is matched by ``rule`` (so a
    subscription to ``#`` is covered only by a rule ``#``).

    >>> filter_covered("uagv/v2/#", "uagv/v2/acme/+/state"), filter_covered("uagv/v2/+/r1/order", "uagv/#")
    (True, False)
    """
    pattern, levels = rule.split("/"), subscription.split("/")
    for k, want in enumerate(pattern):
        if want == "#":
            return True
        if k >= len(levels) or levels[k] == "#" or (want != "+" and want != levels[k]):
            return False
    return len(pattern) == len(levels)


@dataclass(frozen=True)
class Rule:
    access: str  # read, write, readwrite, deny
    topic: str
    line: int = 0

    def grants(self, access: str) -> bool:
        return self.access == "readwrite" or self.access == access


@dataclass
class Acl:
    """Mosquitto's ACL model: rules of the anonymous clients (before any ``user`` line), of
    each user, and patterns for everybody with a username. A deny rule that matches wins; else
    any matching rule that grants the access."""

    anonymous: list[Rule] = field(default_factory=list)
    users: dict[str, list[Rule]] = field(default_factory=dict)
    patterns: list[Rule] = field(default_factory=list)
    source: str = "built-in"

    def _rules(self, username: str | None, client_id: str | None) -> list[Rule]:
        if username is None:
            return list(self.anonymous)
        rules = list(self.users.get(username, ()))
        if any(c in username for c in "+#/"):  # it would widen a pattern (Mosquitto denies too)
            return rules
        client = client_id or ""
        if "%c" in "".join(p.topic for p in self.patterns) and any(c in client for c in "+#/"):
            return rules
        rules += [Rule(p.access, p.topic.replace("%u", username).replace("%c", client), p.line) for p in self.patterns]
        return rules

    def allowed(self, username: str | None, client_id: str | None, topic: str, access: str) -> bool:
        """Whether the client may ``access`` ("read" or "write") the concrete ``topic``."""
        rules = [r for r in self._rules(username, client_id) if topic_matches(r.topic, topic)]
        return not any(r.access == "deny" for r in rules) and any(r.grants(access) for r in rules)

    def may_subscribe(self, username: str | None, client_id: str | None, topic_filter: str) -> bool:
        """Whether the client may subscribe to ``topic_filter``: a read rule covers all of it
        (and no deny rule overlaps it)."""
        rules = self._rules(username, client_id)
        if any(r.access == "deny" and (filter_covered(r.topic, topic_filter) or filter_covered(topic_filter, r.topic)) for r in rules):
            return False
        return any(r.grants("read") and filter_covered(r.topic, topic_filter) for r in rules)


def parse_acl(text: str, source: str) -> Acl:
    """An :class:`Acl` from the text of a Mosquitto ``acl_file``; a bad line is an InputError
    naming ``source`` and the line."""
    acl = Acl(source=source)
    current: list[Rule] = acl.anonymous
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        keyword, _, rest = line.partition(" ")
        rest = rest.strip()
        if keyword == "user":
            if not rest:
                raise InputError(f"{source}:{number}: 'user' needs a username")
            current = acl.users.setdefault(rest, [])
            continue
        if keyword not in ("topic", "pattern"):
            raise InputError(f"{source}:{number}: {keyword!r} is not an ACL line (user, topic or pattern)")
        access, _, topic = rest.partition(" ")
        if access not in ACCESSES or not topic.strip():
            access, topic = "readwrite", rest
        topic = topic.strip()
        if not topic or " " in topic and access != "readwrite":
            raise InputError(f"{source}:{number}: {keyword} needs [read|write|readwrite|deny] TOPIC")
        problem = _check_filter(topic)
        if problem is not None:
            raise InputError(f"{source}:{number}: {problem}")
        if keyword == "topic" and ("%u" in topic or "%c" in topic):
            raise InputError(f"{source}:{number}: %u and %c are for 'pattern' lines, not 'topic'")
        (acl.patterns if keyword == "pattern" else current).append(Rule(access, topic, number))
    return acl


def load_acl(path: str | os.PathLike) -> Acl:
    """The ACL of a Mosquitto ``acl_file`` (InputError naming file and line if malformed)."""
    text = _read_text(path, "ACL file")
    if not _lines(text):
        raise InputError(f"{path}: an empty ACL file (it would let nobody publish anything)")
    return parse_acl(text, str(path))


def builtin_acl_text(interface_name: str = "uagv", master: str = "master") -> str:
    """The built-in ACL as a Mosquitto ``acl_file``: the master control writes orders and
    instant actions and reads everything; each AGV (username = serial number) writes only its
    own state, connection, visualization and factsheet and reads its own orders.

    >>> print(builtin_acl_text("uagv", "master").splitlines()[2])
    topic write uagv/v2/+/+/order
    """
    root = f"{interface_name}/v2"
    lines = [f"# attnplan broker's built-in ACL (interface {interface_name}, master control {master!r}); also a Mosquitto acl_file",
             f"user {master}"]
    lines += [f"topic write {root}/+/+/{kind}" for kind in MASTER_WRITES]
    lines += [f"topic read {root}/#", ""]
    lines += [f"pattern write {root}/+/%u/{kind}" for kind in AGV_WRITES]
    lines += [f"pattern read {root}/+/%u/{kind}" for kind in MASTER_WRITES]
    return "\n".join(lines) + "\n"


def builtin_acl(interface_name: str = "uagv", master: str = "master") -> Acl:
    return parse_acl(builtin_acl_text(interface_name, master), "built-in ACL")


# -- the broker's policy -----------------------------------------------------------------------


@dataclass
class BrokerPolicy:
    """What the embedded broker enforces: who may connect (``passwords``; with ``cert_ca`` a
    client certificate, its common name the username), what each may read and write
    (``acl``), the retained rule and the size limit. ``acl`` None: every client may do
    everything (``--allow-anonymous``, demos on loopback)."""

    passwords: dict[str, str] | None = None
    acl: Acl | None = None
    allow_anonymous: bool = False
    client_certificates: bool = False
    max_message_size: int = MAX_MESSAGE_SIZE
    _verified: set[bytes] = field(default_factory=set, repr=False)

    def password_ok(self, username: str, password: str) -> bool:
        """Whether the password is the user's; a success is remembered (as a digest), so that a
        reconnecting client does not pay the hash again."""
        if self.passwords is None or username not in self.passwords:
            return False
        key = hashlib.sha256(f"{username}\0{password}\0{self.passwords[username]}".encode()).digest()
        if key in self._verified:
            return True
        if verify_password(password, self.passwords[username]):
            self._verified.add(key)
            return True
        return False
