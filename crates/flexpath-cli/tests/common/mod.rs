//! Helpers shared by the browser tests.

use std::path::PathBuf;

/// Debian's Chromium (or `$CHROMIUM`), if installed; `None` (after checking that
/// `FLEXPATH_REQUIRE_BROWSER` does not demand one) means the browser check is skipped, loudly.
pub(crate) fn chromium(what: &str) -> Option<PathBuf> {
    let found = std::env::var_os("CHROMIUM").map(PathBuf::from).or_else(|| {
        ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
            .iter()
            .map(PathBuf::from)
            .find(|p| p.exists())
    });
    if found.is_none() {
        assert!(
            std::env::var_os("FLEXPATH_REQUIRE_BROWSER").is_none(),
            "FLEXPATH_REQUIRE_BROWSER is set but no chromium was found"
        );
        eprintln!(
            "\n*** SKIPPED the browser check of {what}: no chromium (install Debian's `chromium`, or set CHROMIUM) ***\n"
        );
    }
    found
}
