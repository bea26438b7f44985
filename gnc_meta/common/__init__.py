"""The ground floor: errors shown to users, atomic files and manifests (io), where results go (layout)."""
