"""An SROS2 keystore made with the openssl command line, laid out as `ros2 security
create_keystore` and `create_enclave` make it: public/ and private/ with an identity CA and a
permissions CA, enclaves/governance.p7s, and per enclave its key, its certificate (subject
CN=<enclave name>), its signed permissions and links to the CAs and the governance.

    python tests/rclpy/sros_keystore.py KEYSTORE /grasp_detector /camera
"""

import os
import subprocess
import sys
from pathlib import Path

# As sros2's default governance (nobody unauthenticated; discovery, liveliness and every topic
# encrypted; RTPS messages signed) but for data_protection_kind: RustDDS 0.15.1 fails to decrypt
# payloads it encrypted itself (ring's 'Unspecified' error, every image and grasp lost), so the
# payload is encrypted with its whole submessage (metadata_protection_kind ENCRYPT) instead.
GOVERNANCE = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
      <domains>
        <id_range><min>0</min><max>232</max></id_range>
      </domains>
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>SIGN</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>NONE</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
"""

# ROS topics (rt/), service requests and replies (rq/, rr/) and rmw's graph topic.
TOPICS = ["rt/*", "rq/*", "rr/*", "ros_discovery_info"]


def permissions_xml(enclave):
    topics = "".join(f"<topic>{t}</topic>" for t in TOPICS)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="{enclave}">
      <subject_name>CN={enclave}</subject_name>
      <validity>
        <not_before>2020-01-01T00:00:00</not_before>
        <not_after>2120-01-01T00:00:00</not_after>
      </validity>
      <allow_rule>
        <domains><id_range><min>0</min><max>232</max></id_range></domains>
        <publish><topics>{topics}</topics></publish>
        <subscribe><topics>{topics}</topics></subscribe>
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
"""


def openssl(*args):
    subprocess.run(["openssl", *args], check=True, capture_output=True)


def subject(cn):
    # openssl's -subj separates fields with '/': the ones in an enclave name are escaped.
    return "/CN=" + cn.replace("/", "\\/")


def new_key(path):
    openssl("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", str(path))


def smime_sign(src, dst, ks):
    # S/MIME with a detached signature and the document as text, as sros2 signs them.
    openssl("smime", "-sign", "-text", "-in", str(src), "-out", str(dst),
            "-signer", str(ks / "public" / "permissions_ca.cert.pem"),
            "-inkey", str(ks / "private" / "permissions_ca.key.pem"))


def create_keystore(ks):
    ks = Path(ks)
    for d in ("public", "private", "enclaves"):
        (ks / d).mkdir(parents=True, exist_ok=True)
    for ca in ("identity_ca", "permissions_ca"):
        key = ks / "private" / f"{ca}.key.pem"
        new_key(key)
        openssl("req", "-new", "-x509", "-sha256", "-days", "3650", "-key", str(key),
                "-subj", subject(f"sros2_{ca}"), "-out", str(ks / "public" / f"{ca}.cert.pem"))
    (ks / "enclaves" / "governance.xml").write_text(GOVERNANCE)
    smime_sign(ks / "enclaves" / "governance.xml", ks / "enclaves" / "governance.p7s", ks)
    return ks


def create_enclave(ks, name, serial):
    ks = Path(ks)
    d = ks / "enclaves" / name.strip("/")
    d.mkdir(parents=True, exist_ok=True)
    new_key(d / "key.pem")
    openssl("req", "-new", "-sha256", "-key", str(d / "key.pem"), "-subj", subject(name),
            "-out", str(d / "req.pem"))
    openssl("x509", "-req", "-sha256", "-days", "3650", "-in", str(d / "req.pem"),
            "-CA", str(ks / "public" / "identity_ca.cert.pem"),
            "-CAkey", str(ks / "private" / "identity_ca.key.pem"),
            "-set_serial", str(serial), "-out", str(d / "cert.pem"))
    (d / "req.pem").unlink()
    (d / "permissions.xml").write_text(permissions_xml(name))
    smime_sign(d / "permissions.xml", d / "permissions.p7s", ks)
    # The CAs and the governance are links into the keystore, as sros2 makes them.
    for link, target in (("identity_ca.cert.pem", ks / "public" / "identity_ca.cert.pem"),
                         ("permissions_ca.cert.pem", ks / "public" / "permissions_ca.cert.pem"),
                         ("governance.p7s", ks / "enclaves" / "governance.p7s")):
        (d / link).symlink_to(os.path.relpath(target, d))
    return d


if __name__ == "__main__":
    root = create_keystore(sys.argv[1])
    for i, enclave in enumerate(sys.argv[2:], start=1):
        print(create_enclave(root, enclave, i))
