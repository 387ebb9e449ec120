//! Hub ids against caches laid out on disk (blobs, refs, snapshots, links), offline.

//! Caches laid out on disk as huggingface_hub writes them; every resolve runs offline, so no test
//! touches the network.
use super::*;
use std::fs;

const COMMIT: &str = "0123456789abcdef0123456789abcdef01234567";
const OTHER: &str = "89abcdef0123456789abcdef0123456789abcdef";
const TRANSFORMERS: [&str; 2] = ["config.json", "model.safetensors"];

/// A scratch hub cache under the system temp folder, removed on drop.
struct Cache {
    root: PathBuf,
}

impl Cache {
    fn new(test: &str) -> Cache {
        let root = std::env::temp_dir().join(format!("dino-sd-hub-{}-{test}", std::process::id()));
        let _ = fs::remove_dir_all(&root);
        fs::create_dir_all(&root).unwrap();
        Cache { root }
    }

    fn repo_dir(&self, repo: &str) -> PathBuf {
        self.root
            .join(format!("models--{}", repo.replace('/', "--")))
    }

    fn snapshot(&self, repo: &str, commit: &str) -> PathBuf {
        self.repo_dir(repo).join("snapshots").join(commit)
    }

    fn set_ref(&self, repo: &str, revision: &str, text: &str) {
        let path = self.repo_dir(repo).join("refs").join(revision);
        fs::create_dir_all(path.parent().unwrap()).unwrap();
        fs::write(path, text).unwrap();
    }

    /// `name` as the hub writes it: its contents in blobs/, a relative link in the snapshot.
    #[cfg(unix)]
    fn linked(&self, repo: &str, commit: &str, name: &str, contents: &str) -> PathBuf {
        let etag = format!("{:016x}", fnv1a(contents));
        let blob = self.repo_dir(repo).join("blobs").join(&etag);
        fs::create_dir_all(blob.parent().unwrap()).unwrap();
        fs::write(&blob, contents).unwrap();
        // From snapshots/<commit>/<name> back up to the repo folder.
        let up = "../".repeat(Path::new(name).components().count() + 1);
        let link = self.snapshot(repo, commit).join(name);
        fs::create_dir_all(link.parent().unwrap()).unwrap();
        std::os::unix::fs::symlink(format!("{up}blobs/{etag}"), &link).unwrap();
        link
    }

    /// `name` as a plain file in the snapshot, as the hub writes where links are unavailable.
    fn plain(&self, repo: &str, commit: &str, name: &str, contents: &str) -> PathBuf {
        let path = self.snapshot(repo, commit).join(name);
        fs::create_dir_all(path.parent().unwrap()).unwrap();
        fs::write(&path, contents).unwrap();
        path
    }
}

impl Drop for Cache {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.root);
    }
}

fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

fn id(s: &str) -> RepoId {
    RepoId::parse(s).unwrap_or_else(|| panic!("{s:?} should parse as a repo id"))
}

fn offline_error(cache: &Cache, repo: &str, wanted: &[&str]) -> String {
    resolve_in(&cache.root, true, &id(repo), wanted)
        .unwrap_err()
        .to_string()
}

fn assert_mentions(text: &str, parts: &[&str]) {
    for part in parts {
        assert!(
            text.contains(part),
            "{part:?} missing from the message: {text}"
        );
    }
}

#[test]
fn parse_accepts_hub_ids() {
    let cases = [
        ("facebook/dinov2-base", "facebook/dinov2-base", "main"),
        (
            "depth-anything/Depth-Anything-V2-Small-hf",
            "depth-anything/Depth-Anything-V2-Small-hf",
            "main",
        ),
        ("org/name@v1.0", "org/name", "v1.0"),
        ("org/name@refs/pr/1", "org/name", "refs/pr/1"),
        (
            "org/name.v2_x@0123456789abcdef0123456789abcdef01234567",
            "org/name.v2_x",
            COMMIT,
        ),
    ];
    for (text, repo, revision) in cases {
        let parsed = id(text);
        assert_eq!(
            (parsed.repo.as_str(), parsed.revision.as_str()),
            (repo, revision),
            "{text}"
        );
    }
    assert_eq!(
        id("facebook/dinov2-base").folder_name(),
        "models--facebook--dinov2-base"
    );
}

#[test]
fn parse_rejects_paths_and_malformed_ids() {
    let rejected = [
        "./a/b",
        "a/b/c",
        "../x/y",
        "a/",
        "/abs/path",
        "/a",
        "ab",
        "",
        "a/b@",
        "a/b@../x",
        "a/b@x/../y",
        "a/b@/x",
        "a/b@x/",
        "a/b@.x",
        "-a/b",
        "a/.b",
        "a--b/c",
        "a/b..c",
        "a b/c",
        "a/b@c@d",
        "a\\b/c",
    ];
    for text in rejected {
        assert_eq!(
            RepoId::parse(text),
            None,
            "{text:?} should not parse as a repo id"
        );
    }
}

#[test]
fn parse_leaves_existing_paths_alone() {
    // Tests run in the package root, where src/lib.rs exists: the same shape, not a repo id.
    assert!(Path::new("src/lib.rs").exists());
    assert_eq!(RepoId::parse("src/lib.rs"), None);
    assert!(RepoId::parse("src/no-such-file.rs").is_some());
}

#[cfg(unix)]
#[test]
fn resolves_main_through_blob_links() {
    let cache = Cache::new("links");
    cache.linked("org/name", COMMIT, "config.json", "{}");
    cache.linked("org/name", COMMIT, "model.safetensors", "weights");
    cache.set_ref("org/name", "main", &format!("{COMMIT}\n"));
    let want = cache.snapshot("org/name", COMMIT);
    for text in ["org/name", "org/name@main", &format!("org/name@{COMMIT}")] {
        assert_eq!(
            resolve_in(&cache.root, true, &id(text), &TRANSFORMERS).unwrap(),
            want,
            "{text}"
        );
    }
    let read = fs::read_to_string(want.join("model.safetensors")).unwrap();
    assert_eq!(read, "weights");
}

#[test]
fn resolves_named_branch_refs() {
    let cache = Cache::new("branch");
    cache.plain("org/name", OTHER, "config.json", "{}");
    cache.plain("org/name", OTHER, "model.safetensors", "weights");
    cache.set_ref("org/name", "dev", OTHER);
    cache.set_ref("org/name", "refs/pr/1", OTHER);
    let want = cache.snapshot("org/name", OTHER);
    for text in ["org/name@dev", "org/name@refs/pr/1"] {
        assert_eq!(
            resolve_in(&cache.root, true, &id(text), &TRANSFORMERS).unwrap(),
            want,
            "{text}"
        );
    }
    // No refs/main: the default branch is not cached, whatever other branches are.
    assert_mentions(
        &offline_error(&cache, "org/name", &TRANSFORMERS),
        &["not in the hub cache"],
    );
}

#[test]
fn resolves_a_commit_hash_without_refs() {
    let cache = Cache::new("hash");
    cache.plain("org/name", COMMIT, "vits.pth", "weights");
    let repo = id(&format!("org/name@{COMMIT}"));
    let want = cache.snapshot("org/name", COMMIT);
    assert_eq!(
        resolve_in(&cache.root, true, &repo, &["vits.pth"]).unwrap(),
        want
    );
    // Empty `wanted`: the snapshot's own weights, here its single .pth.
    assert_eq!(resolve_in(&cache.root, true, &repo, &[]).unwrap(), want);
}

#[test]
fn offline_missing_file_names_cache_and_command() {
    let cache = Cache::new("missing");
    cache.plain("org/name", COMMIT, "config.json", "{}");
    cache.set_ref("org/name", "main", COMMIT);
    cache.set_ref("org/name", "dev", COMMIT);
    let snapshot = cache.snapshot("org/name", COMMIT).display().to_string();
    let text = offline_error(&cache, "org/name", &TRANSFORMERS);
    let parts = [
        snapshot.as_str(),
        "lacks model.safetensors",
        "`hf download org/name model.safetensors`",
        "`huggingface-cli download org/name model.safetensors`",
        "HF_HUB_OFFLINE",
        "HF_HUB_CACHE",
    ];
    assert_mentions(&text, &parts);
    let text = offline_error(&cache, "org/name@dev", &TRANSFORMERS);
    assert_mentions(
        &text,
        &["`hf download org/name model.safetensors --revision dev`"],
    );
}

#[test]
fn offline_uncached_repo_names_cache_and_command() {
    let cache = Cache::new("uncached");
    let text = offline_error(&cache, "org/name", &TRANSFORMERS);
    let dir = cache.repo_dir("org/name").display().to_string();
    let parts = [
        dir.as_str(),
        "org/name@main is not in the hub cache",
        "`hf download org/name config.json model.safetensors`",
        "HF_HUB_OFFLINE",
    ];
    assert_mentions(&text, &parts);
    // Nothing wanted in particular: the whole repo.
    assert_mentions(
        &offline_error(&cache, "org/name", &[]),
        &["`hf download org/name`"],
    );
}

#[cfg(unix)]
#[test]
fn links_out_of_the_repo_folder_are_refused() {
    let cache = Cache::new("escape");
    let outside = cache.root.join("outside.safetensors");
    fs::write(&outside, "elsewhere").unwrap();
    cache.linked("org/name", COMMIT, "config.json", "{}");
    let link = cache.snapshot("org/name", COMMIT).join("model.safetensors");
    std::os::unix::fs::symlink(&outside, &link).unwrap();
    cache.set_ref("org/name", "main", COMMIT);
    let text = offline_error(&cache, "org/name", &TRANSFORMERS);
    assert_mentions(
        &text,
        &[
            "outside the repo's cache folder",
            "refused",
            &link.display().to_string(),
        ],
    );

    // A snapshot folder that is itself a link out.
    fs::create_dir_all(cache.repo_dir("org/other").join("snapshots")).unwrap();
    std::os::unix::fs::symlink(
        cache.snapshot("org/name", COMMIT),
        cache.snapshot("org/other", COMMIT),
    )
    .unwrap();
    cache.set_ref("org/other", "main", COMMIT);
    assert_mentions(
        &offline_error(&cache, "org/other", &["config.json"]),
        &["refused"],
    );
}

#[cfg(unix)]
#[test]
fn a_link_to_a_deleted_blob_is_reported() {
    let cache = Cache::new("dangling");
    cache.linked("org/name", COMMIT, "config.json", "{}");
    cache.linked("org/name", COMMIT, "model.safetensors", "weights");
    cache.set_ref("org/name", "main", COMMIT);
    fs::remove_file(
        cache
            .repo_dir("org/name")
            .join("blobs")
            .join(format!("{:016x}", fnv1a("weights"))),
    )
    .unwrap();
    assert_mentions(
        &offline_error(&cache, "org/name", &TRANSFORMERS),
        &["blob is gone", "download again"],
    );
}

#[test]
fn a_ref_that_is_no_commit_hash_is_refused() {
    let cache = Cache::new("garbage");
    cache.plain("org/name", COMMIT, "config.json", "{}");
    cache.set_ref("org/name", "main", "not a commit\n");
    let ref_path = cache.repo_dir("org/name").join("refs").join("main");
    let text = offline_error(&cache, "org/name", &TRANSFORMERS);
    assert_mentions(
        &text,
        &[
            &ref_path.display().to_string(),
            "not a 40-hex commit hash",
            "hf download org/name",
        ],
    );
}

#[test]
fn a_ref_to_a_missing_snapshot_is_reported() {
    let cache = Cache::new("nosnapshot");
    cache.set_ref("org/name", "main", COMMIT);
    let snapshot = cache.snapshot("org/name", COMMIT).display().to_string();
    let text = offline_error(&cache, "org/name", &TRANSFORMERS);
    assert_mentions(
        &text,
        &[
            &snapshot,
            "refs/main names commit",
            "snapshot folder is missing",
        ],
    );
    let text = offline_error(&cache, &format!("org/name@{OTHER}"), &TRANSFORMERS);
    assert_mentions(&text, &["no snapshot of commit"]);
}

#[test]
fn traversing_revisions_and_file_names_are_refused() {
    let cache = Cache::new("traverse");
    for revision in ["../../../etc", "refs/../../x", "/abs"] {
        let repo = RepoId {
            repo: "org/name".into(),
            revision: revision.into(),
        };
        let err = resolve_in(&cache.root, true, &repo, &TRANSFORMERS).unwrap_err();
        assert!(matches!(err, Error::Config(_)), "{revision}: {err}");
    }
    let repo = RepoId {
        repo: "../name".into(),
        revision: "main".into(),
    };
    assert!(matches!(
        resolve_in(&cache.root, true, &repo, &[]),
        Err(Error::Config(_))
    ));
    let err = resolve_in(&cache.root, true, &id("org/name"), &["../../secret"]).unwrap_err();
    assert_mentions(&err.to_string(), &["must be a path inside the repo"]);
}

#[test]
fn an_index_brings_in_its_shards() {
    let cache = Cache::new("shards");
    let index = r#"{"metadata": {}, "weight_map": {"a": "model-00001-of-00002.safetensors",
        "b": "model-00002-of-00002.safetensors", "c": "model-00001-of-00002.safetensors"}}"#;
    cache.plain("org/name", COMMIT, "config.json", "{}");
    cache.plain("org/name", COMMIT, INDEX, index);
    cache.plain(
        "org/name",
        COMMIT,
        "model-00001-of-00002.safetensors",
        "one",
    );
    cache.set_ref("org/name", "main", COMMIT);
    let text = offline_error(&cache, "org/name", &["config.json", INDEX]);
    assert_mentions(&text, &["lacks model-00002-of-00002.safetensors"]);
    assert!(!text.contains("lacks model-00001"), "{text}");
    cache.plain(
        "org/name",
        COMMIT,
        "model-00002-of-00002.safetensors",
        "two",
    );
    let want = cache.snapshot("org/name", COMMIT);
    assert_eq!(
        resolve_in(&cache.root, true, &id("org/name"), &["config.json", INDEX]).unwrap(),
        want
    );
    assert_eq!(
        resolve_in(&cache.root, true, &id("org/name"), &[]).unwrap(),
        want
    );

    cache.plain(
        "org/name",
        COMMIT,
        INDEX,
        r#"{"weight_map": {"a": "../../escape.safetensors"}}"#,
    );
    assert_mentions(
        &offline_error(&cache, "org/name", &[INDEX]),
        &["must be a path inside the repo"],
    );
}

#[test]
fn wanted_files_pick_by_priority() {
    let cache = Cache::new("wanted");
    let cases: [(&[&str], &[&str]); 6] = [
        (
            &["config.json", "model.safetensors", TORCH_BIN, "x.pth"],
            &["config.json", "model.safetensors"],
        ),
        (
            &["config.json", INDEX, "s1.safetensors", TORCH_BIN],
            &["config.json", INDEX, "s1.safetensors"],
        ),
        (
            &["config.json", TORCH_BIN, "x.pth"],
            &["config.json", TORCH_BIN],
        ),
        (
            &["README.md", "depth_anything_v2_vits.pth"],
            &["depth_anything_v2_vits.pth"],
        ),
        (&["a.pth", "b.pth"], &[]),
        (&["README.md"], &[]),
    ];
    for (n, (files, want)) in cases.iter().enumerate() {
        let commit = format!("{n:040x}");
        for file in *files {
            let index = r#"{"weight_map": {"k": "s1.safetensors"}}"#;
            cache.plain(
                "org/name",
                &commit,
                file,
                if *file == INDEX { index } else { "" },
            );
        }
        assert_eq!(
            wanted_files(&cache.snapshot("org/name", &commit)),
            *want,
            "{files:?}"
        );
    }
    assert!(wanted_files(&cache.root.join("no-such-folder")).is_empty());
}

#[test]
fn locate_keeps_paths_and_resolves_repo_ids() {
    let cache = Cache::new("locate");
    let here = Path::new("src/lib.rs");
    assert_eq!(locate_in(&cache.root, true, here).unwrap(), here);
    cache.plain("org/name", COMMIT, "config.json", "{}");
    cache.plain("org/name", COMMIT, "model.safetensors", "weights");
    cache.set_ref("org/name", "main", COMMIT);
    let snapshot = cache.snapshot("org/name", COMMIT);
    assert_eq!(
        locate_in(&cache.root, true, Path::new("org/name")).unwrap(),
        snapshot
    );
    cache.plain("org/pth", OTHER, "depth_anything_v2_vits.pth", "weights");
    let pth = cache
        .snapshot("org/pth", OTHER)
        .join("depth_anything_v2_vits.pth");
    let arg = format!("org/pth@{OTHER}");
    assert_eq!(locate_in(&cache.root, true, Path::new(&arg)).unwrap(), pth);
}

#[test]
fn locate_names_both_readings() {
    let cache = Cache::new("neither");
    let text = locate_in(&cache.root, true, Path::new("no/such/file.safetensors"))
        .unwrap_err()
        .to_string();
    assert_mentions(
        &text,
        &[
            "no/such/file.safetensors",
            "no such file or hub repo id",
            "ORG/NAME@REVISION",
        ],
    );
    let text = locate_in(&cache.root, true, Path::new("org/missing"))
        .unwrap_err()
        .to_string();
    let parts = [
        "no such file or hub repo id",
        "no local file or folder",
        "as a hub repo",
        "`hf download org/missing`",
    ];
    assert_mentions(&text, &parts);
}
