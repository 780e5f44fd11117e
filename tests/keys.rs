//! `hedpf keys` and `hedpf audit` run as an operator would, beside the real `hedpf serve`
//! on the same data dir: a key made on the command line is shown once, works at once and
//! is refused once revoked; the store keeps only its hash; the audit log says who did it.

#[path = "common/server.rs"]
mod server;

use std::path::Path;
use std::process::Command;

fn hedpf(dir: &Path, args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_hedpf"))
        .arg(args[0])
        .arg("--data-dir")
        .arg(dir)
        .args(&args[1..])
        .env("HEDPF_LOG", "warn")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "hedpf {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[tokio::test]
async fn a_key_made_on_the_command_line_works_until_revoked() {
    let dir = tempfile::tempdir().unwrap();
    let server = server::start(dir.path(), &[]);
    // No keys anywhere yet: loopback without authentication, as before labs.
    let open = server
        .client
        .get(server.url("/v1/recordings"))
        .send()
        .await
        .unwrap();
    assert_eq!(open.status(), 200);

    let made = hedpf(dir.path(), &["keys", "create", "--lab", "vibration-lab"]);
    let lines: Vec<&str> = made.lines().collect();
    assert_eq!(lines.len(), 2, "{made}");
    let id = lines[0].split_whitespace().nth(1).unwrap().to_owned();
    assert!(lines[0].contains("\"vibration-lab\""), "{made}");
    let key = lines[1].trim();
    assert!(key.starts_with("hedpf_") && key.len() == 6 + 64, "{key}");

    // Listed by id and lab, never by key; the database holds no copy of it.
    let listed = hedpf(dir.path(), &["keys", "list"]);
    assert!(
        listed.contains(&id) && listed.contains("vibration-lab") && listed.contains("active"),
        "{listed}"
    );
    assert!(!listed.contains(key));
    let db = std::fs::read(dir.path().join("hedpf.sqlite")).unwrap();
    assert!(
        !db.windows(key.len()).any(|w| w == key.as_bytes()),
        "the key is stored"
    );

    // Now a key exists, so requests need one; this one works at once.
    let anonymous = server
        .client
        .get(server.url("/v1/recordings"))
        .send()
        .await
        .unwrap();
    assert_eq!(anonymous.status(), 401);
    let created = server
        .client
        .post(server.url("/v1/recordings"))
        .bearer_auth(key)
        .json(&serde_json::json!({ "name": "beam", "fps": 100.0 }))
        .send()
        .await
        .unwrap();
    assert_eq!(created.status(), 201);
    let recording: serde_json::Value = created.json().await.unwrap();

    let revoked = hedpf(dir.path(), &["keys", "revoke", &id]);
    assert!(revoked.contains("revoked"), "{revoked}");
    let refused = server
        .client
        .get(server.url("/v1/recordings"))
        .bearer_auth(key)
        .send()
        .await
        .unwrap();
    assert_eq!(refused.status(), 401);

    let audit = hedpf(dir.path(), &["audit", "--lab", "vibration-lab"]);
    let actions: Vec<(&str, &str)> = audit
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split('\t').collect();
            (f[3], f[4])
        })
        .collect();
    assert_eq!(
        actions,
        vec![
            ("key.revoked", id.as_str()),
            ("recording.created", recording["id"].as_str().unwrap()),
            ("key.created", id.as_str()),
        ],
        "{audit}"
    );
}
