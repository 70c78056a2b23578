"""`wm-cot`: the Cursor-on-Target gateway between the team's world model and TAK clients
(ATAK, WinTAK, iTAK) (issue 15; see docs/cot.md once written).

Sans-IO parts first: `geo` (the map frame on the earth), `cot` (CoT events as XML)."""
