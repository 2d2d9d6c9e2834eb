"""HTTP plumbing: the request deadline and the connection caps, the access log and the JSON
logs, request bodies and their size cap, the answers' headers, problem details and the fast
JSON answers of the hot paths."""
