"""The team-key security layer: every datagram sealed under the team key, checked on receipt.

Sans-IO apart from the small key files. `seal` seals and opens datagrams, `window` guards
against replays, `budget` bounds the decryptions spent on forgeries, `nonces` hands out
never-repeated counters (their mark kept in the node's store), `keys` makes, loads and chooses
team key files, `factory` puts them together for a node. `authority` is the team authority
and what it signs (member certificates, credentials, revocations, their values in the `team`
topic), `team_dir` the files of a team directory (`wmds team`). docs/security.md
describes the formats, the threat model and key handling.
"""

from wmds.security.authority import (
    AuthorityError,
    Certificate,
    Credential,
    Revocation,
    TeamAuthority,
    certificate_from_value,
    certificate_key,
    certificate_value,
    origin_member,
    parse_member_key,
    revocation_from_value,
    revocation_key,
    revocation_value,
    team_id,
    verify_signature,
)
from wmds.security.budget import FailureBudget
from wmds.security.factory import NONCE_FILE_NAME, make_sealer
from wmds.security.keys import (
    ENV_CONFIG_DIR,
    ENV_KEY_FILE,
    KeyFileError,
    ResolvedKey,
    default_key_path,
    generate_key_file,
    key_file_warning,
    load_key,
    resolve_team_key,
)
from wmds.security.nonces import (
    COUNTER_MAX,
    MarkStore,
    MemoryNonceSource,
    NonceError,
    NonceSource,
    StoreNonceSource,
    read_counter_file,
)
from wmds.security.seal import (
    INSECURE_WARNING,
    MAX_OVERHEAD,
    DatagramSealer,
    PlainSealer,
    SealError,
    TeamSealer,
    derive_subkey,
    key_id,
    status_line,
)
from wmds.security.team_dir import TeamFileError, load_credential, load_revocation
from wmds.security.window import ReplayWindow, SenderWindows

__all__ = [
    "COUNTER_MAX",
    "ENV_CONFIG_DIR",
    "ENV_KEY_FILE",
    "INSECURE_WARNING",
    "MAX_OVERHEAD",
    "NONCE_FILE_NAME",
    "AuthorityError",
    "Certificate",
    "Credential",
    "DatagramSealer",
    "FailureBudget",
    "KeyFileError",
    "MarkStore",
    "MemoryNonceSource",
    "NonceError",
    "NonceSource",
    "PlainSealer",
    "ReplayWindow",
    "ResolvedKey",
    "Revocation",
    "SealError",
    "SenderWindows",
    "StoreNonceSource",
    "TeamAuthority",
    "TeamFileError",
    "TeamSealer",
    "certificate_from_value",
    "certificate_key",
    "certificate_value",
    "default_key_path",
    "derive_subkey",
    "generate_key_file",
    "key_file_warning",
    "key_id",
    "load_credential",
    "load_key",
    "load_revocation",
    "make_sealer",
    "origin_member",
    "parse_member_key",
    "read_counter_file",
    "resolve_team_key",
    "revocation_from_value",
    "revocation_key",
    "revocation_value",
    "status_line",
    "team_id",
    "verify_signature",
]
