"""`wm-cot`: the Cursor-on-Target gateway between the team's world model and TAK clients
(ATAK, WinTAK, iTAK); docs/cot.md.

Sans-IO: `geo` (the map frame on the earth), `cot` (CoT events as XML), `proto` (TAK protocol
v1), `framing` (mesh datagrams and streams), `mapping` and `outbox` (what TAK is shown, and
when), `intake` (what TAK sends in). The asyncio shell: `transport` and `mesh_socket` (the links
to TAK), `gateway` (the member between the two), `cli` (the command)."""
