"""WPA2-PSK key hierarchy: PMK (PBKDF2), PTK (PRF-512 / SHA-256 KDF), EAPOL-Key MIC (v1 MD5, v2 SHA1, v3 CMAC)."""

from __future__ import annotations

import hashlib
import hmac
import struct

__all__ = ["pmk", "prf", "ptk", "kck", "mic", "pmkid"]


def pmk(passphrase: str | bytes, ssid: bytes | str) -> bytes:
    """PMK = PBKDF2-HMAC-SHA1(passphrase, SSID, 4096, 32) (IEEE 802.11-2016 J.4)."""
    pw = passphrase.encode() if isinstance(passphrase, str) else passphrase
    salt = ssid.encode() if isinstance(ssid, str) else ssid
    return hashlib.pbkdf2_hmac("sha1", pw, salt, 4096, 32)


def prf(key: bytes, label: bytes, data: bytes, nbytes: int) -> bytes:
    """IEEE 802.11 PRF-n: HMAC-SHA1(key, label || 0 || data || i) counter mode, truncated to nbytes."""
    out = b""
    i = 0
    while len(out) < nbytes:
        out += hmac.new(key, label + b"\0" + data + bytes([i]), hashlib.sha1).digest()
        i += 1
    return out[:nbytes]


def kdf_sha256(key: bytes, label: bytes, context: bytes, nbits: int) -> bytes:
    """IEEE 802.11 KDF-Hash-Length with SHA-256 (key descriptor version 3 / AKM 6)."""
    out = b""
    i = 1
    while len(out) * 8 < nbits:
        out += hmac.new(key, struct.pack("<H", i) + label + context + struct.pack("<H", nbits), hashlib.sha256).digest()
        i += 1
    return out[: nbits // 8]


def _pair(aa: bytes, spa: bytes, anonce: bytes, snonce: bytes) -> bytes:
    return min(aa, spa) + max(aa, spa) + min(anonce, snonce) + max(anonce, snonce)


def ptk(pmk_: bytes, aa: bytes, spa: bytes, anonce: bytes, snonce: bytes, version: int = 2) -> bytes:
    """PTK (64 bytes: KCK 0:16, KEK 16:32, TK 32:48, ...) from the PMK and the handshake's addresses/nonces."""
    data = _pair(aa, spa, anonce, snonce)
    if version == 3:
        return kdf_sha256(pmk_, b"Pairwise key expansion", data, 384)
    return prf(pmk_, b"Pairwise key expansion", data, 64)


def kck(ptk_: bytes) -> bytes:
    return ptk_[:16]


def mic(kck_: bytes, eapol_mic_zeroed: bytes, key_descriptor_version: int) -> bytes:
    """EAPOL-Key MIC over the PDU with the MIC zeroed: v1 HMAC-MD5, v2 HMAC-SHA1[0:16], v3 AES-128-CMAC."""
    if key_descriptor_version == 1:
        return hmac.new(kck_, eapol_mic_zeroed, hashlib.md5).digest()
    if key_descriptor_version == 2:
        return hmac.new(kck_, eapol_mic_zeroed, hashlib.sha1).digest()[:16]
    if key_descriptor_version == 3:
        from cryptography.hazmat.primitives.ciphers import algorithms
        from cryptography.hazmat.primitives.cmac import CMAC

        c = CMAC(algorithms.AES(kck_))
        c.update(eapol_mic_zeroed)
        return c.finalize()
    raise ValueError(f"unsupported key descriptor version {key_descriptor_version}")


def pmkid(pmk_: bytes, aa: bytes, spa: bytes) -> bytes:
    """PMKID = HMAC-SHA1(PMK, "PMK Name" || AA || SPA)[0:16] (proves only the AP side)."""
    return hmac.new(pmk_, b"PMK Name" + aa + spa, hashlib.sha1).digest()[:16]
