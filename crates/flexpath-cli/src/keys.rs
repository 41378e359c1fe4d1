//! Shared keys for authenticated live inputs: `flexpath keygen`, and reading a key file with
//! a warning when other users can read it.

use std::io::Write;
use std::path::Path;

use anyhow::{bail, Context, Result};
use flexpath_rt::udp::{Key, KEY_LEN};

use crate::args::KeygenArgs;

/// Reads the key file at `path`, warning on stderr when it is readable by other users.
pub(crate) fn load_key(path: &Path) -> Result<Key> {
    let key = Key::read_file(path)?;
    if let Some(warning) = permission_warning(path) {
        eprintln!("flexpath: warning: {warning}");
    }
    Ok(key)
}

/// A warning when the group or other users may read (or write) the key file.
#[cfg(unix)]
pub(crate) fn permission_warning(path: &Path) -> Option<String> {
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(path).ok()?.permissions().mode() & 0o777;
    (mode & 0o077 != 0).then(|| {
        format!(
            "key file {} is accessible to other users (mode {mode:03o}): anyone who reads it \
             can move the probe; `chmod 600 {}`",
            path.display(),
            path.display()
        )
    })
}

/// No permission bits to check here.
#[cfg(not(unix))]
pub(crate) fn permission_warning(_path: &Path) -> Option<String> {
    None
}

/// `flexpath keygen FILE`: 32 bytes from the operating system's random source, written as 64
/// hexadecimal digits and a newline, readable by the owner only.
pub(crate) fn keygen(a: &KeygenArgs) -> Result<()> {
    let mut raw = [0u8; KEY_LEN];
    getrandom::fill(&mut raw)
        .map_err(|e| anyhow::anyhow!("the operating system gave no random bytes: {e}"))?;
    let text: String = raw.iter().map(|b| format!("{b:02x}")).collect::<String>() + "\n";
    if a.out.exists() && !a.force {
        bail!(
            "{} exists: a new key would lock out every sender that has the old one; \
             give --force to replace it",
            a.out.display()
        );
    }
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let mut file = options
        .open(&a.out)
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    // An existing file keeps its mode when it is opened: make it the owner's alone.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        file.set_permissions(std::fs::Permissions::from_mode(0o600))
            .with_context(|| format!("cannot restrict {} to its owner", a.out.display()))?;
    }
    file.write_all(text.as_bytes())
        .and_then(|()| file.sync_all())
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    println!(
        "wrote {} (32 random bytes as 64 hexadecimal digits, readable by its owner only); give \
         it to both ends: `flexpath run ... --key {}` and the sender's --key",
        a.out.display(),
        a.out.display()
    );
    Ok(())
}
