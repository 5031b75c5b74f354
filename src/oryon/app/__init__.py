"""The browser demo (`oryon app`): a standard-library HTTP server, a hand-written page and a canvas
point-cloud viewer, all shipped in the package (no CDN, nothing fetched at run time)."""
