//! Hugging Face hub repo ids as weights arguments: `facebook/dinov2-small` or `ORG/NAME@REVISION`
//! resolves to the repo's snapshot folder in the local hub cache, the one huggingface_hub, transformers
//! and `hf download` share. With the `hub` cargo feature (on by default) files the cache lacks are
//! downloaded into it by the `hf-hub` crate, unless `HF_HUB_OFFLINE` is set.
//!
//! The cache layout (huggingface_hub `file_download.py`, `constants.py`):
//! ```text
//! <root>/models--ORG--NAME/
//!     blobs/<etag>                   file contents, named by their git or sha256 hash
//!     refs/<revision>                a 40-hex commit hash: where a branch or tag pointed when fetched
//!     snapshots/<commit>/<file>      links into ../../blobs (plain files where links are unavailable)
//! ```
//! `<root>` is `$HF_HUB_CACHE`, else `$HF_HOME/hub`, else `$XDG_CACHE_HOME/huggingface/hub`, else
//! `~/.cache/huggingface/hub`. A snapshot file whose link resolves outside its repo's folder is refused.

use crate::error::{Error, Result};
use std::fmt;
use std::path::{Component, Path, PathBuf};

const INDEX: &str = "model.safetensors.index.json";
const SINGLE: &str = "model.safetensors";
const TORCH_BIN: &str = "pytorch_model.bin";
const CONFIG: &str = "config.json";
/// Downloads can move `refs/<revision>` to a newer commit, whose snapshot then needs the files the old
/// one had, and an index's shards are known only once the index is in: a few rounds settle both.
const MAX_ROUNDS: usize = 4;

/// A weights argument that names a hub repo: `ORG/NAME` or `ORG/NAME@REVISION`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RepoId {
    /// `ORG/NAME`.
    pub repo: String,
    /// A branch, tag or 40-hex commit hash; "main" if absent.
    pub revision: String,
}

impl RepoId {
    /// Reads `s` as a repo id, only when it is not an existing local path and has exactly one `/`
    /// between two names of `[A-Za-z0-9._-]` (no leading `.` or `-`, no `..` or `--`, as the hub
    /// requires), optionally followed by `@REVISION` of `[A-Za-z0-9._/-]`.
    pub fn parse(s: &str) -> Option<RepoId> {
        if Path::new(s).exists() {
            return None;
        }
        let (id, revision) = match s.split_once('@') {
            Some((id, rev)) => (id, valid_revision(rev).then_some(rev)?),
            None => (s, "main"),
        };
        valid_repo(id).then(|| RepoId {
            repo: id.to_string(),
            revision: revision.to_string(),
        })
    }

    /// The fields are public, so a built `RepoId` is checked as [`RepoId::parse`] would before its
    /// names become paths in the cache.
    fn check(&self) -> Result<()> {
        match valid_repo(&self.repo) && valid_revision(&self.revision) {
            true => Ok(()),
            false => Err(Error::Config(format!(
                "hub repo {self}: not a valid `ORG/NAME@REVISION` (names of letters, digits, `.`, `_`, \
                 `-`; a revision may add `/` but no part starting with `.`); check the spelling"
            ))),
        }
    }

    /// The repo's folder in the cache: `models--ORG--NAME`.
    pub fn folder_name(&self) -> String {
        format!("models--{}", self.repo.replace('/', "--"))
    }
}

impl fmt::Display for RepoId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}@{}", self.repo, self.revision)
    }
}

fn valid_repo(id: &str) -> bool {
    id.split_once('/')
        .is_some_and(|(org, name)| valid_name(org) && valid_name(name))
}

fn valid_name(s: &str) -> bool {
    let chars_ok = s
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b));
    chars_ok
        && (1..=96).contains(&s.len())
        && !s.starts_with(['.', '-'])
        && !s.contains("..")
        && !s.contains("--")
}

/// Revisions may hold `/` (`refs/pr/1`) and become a path under `refs/`, so none may climb out of it.
fn valid_revision(s: &str) -> bool {
    let chars_ok = s
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"._/-".contains(&b));
    chars_ok
        && !s.is_empty()
        && s.len() <= 255
        && s.split('/')
            .all(|part| !part.is_empty() && !part.starts_with('.'))
}

fn is_commit_hash(s: &str) -> bool {
    s.len() == 40 && s.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'))
}

/// The hub cache root: `$HF_HUB_CACHE` (or the older `$HUGGINGFACE_HUB_CACHE`), else `$HF_HOME/hub`,
/// else `$XDG_CACHE_HOME/huggingface/hub`, else `~/.cache/huggingface/hub`, as huggingface_hub's
/// `constants.py` orders them.
pub fn cache_root() -> PathBuf {
    let var = |key: &str| {
        std::env::var_os(key)
            .filter(|v| !v.is_empty())
            .map(|v| expand_home(PathBuf::from(v)))
    };
    var("HF_HUB_CACHE")
        .or_else(|| var("HUGGINGFACE_HUB_CACHE"))
        .or_else(|| var("HF_HOME").map(|home| home.join("hub")))
        .or_else(|| var("XDG_CACHE_HOME").map(|xdg| xdg.join("huggingface").join("hub")))
        .unwrap_or_else(|| expand_home(PathBuf::from("~/.cache/huggingface/hub")))
}

fn expand_home(path: PathBuf) -> PathBuf {
    match (path.strip_prefix("~"), std::env::home_dir()) {
        (Ok(rest), Some(home)) => home.join(rest),
        _ => path,
    }
}

/// `HF_HUB_OFFLINE` set to 1, ON, YES or TRUE (any case), the values huggingface_hub accepts.
pub fn offline_from_env() -> bool {
    std::env::var("HF_HUB_OFFLINE")
        .is_ok_and(|v| ["1", "ON", "YES", "TRUE"].contains(&v.trim().to_ascii_uppercase().as_str()))
}

/// Resolves `repo` to its snapshot folder `<root>/models--ORG--NAME/snapshots/<commit>/` in the
/// cache of [`cache_root`], downloading the `wanted` files it lacks unless `HF_HUB_OFFLINE` is set;
/// see [`resolve_in`].
pub fn resolve(repo: &RepoId, wanted: &[&str]) -> Result<PathBuf> {
    resolve_in(&cache_root(), offline_from_env(), repo, wanted)
}

/// [`resolve`] in the cache at `root`. The revision is looked up in `refs/<revision>` (a file holding
/// the commit hash), or is itself a commit hash with a `snapshots/<hash>` folder. `wanted` names the
/// files a load needs (e.g. `["config.json", "model.safetensors"]` or a `.pth` name), relative to the
/// repo; an index json among them brings in its shards. Empty `wanted` means [`wanted_files`] of the
/// snapshot, or, when the cache has none, of the repo's listing on the hub.
///
/// Where files are missing and `offline` is false in a build with the `hub` feature, they are
/// downloaded into `root`; otherwise the error names the path looked in, the `hf download` command
/// and `HF_HUB_OFFLINE`.
pub fn resolve_in(root: &Path, offline: bool, repo: &RepoId, wanted: &[&str]) -> Result<PathBuf> {
    repo.check()?;
    let wanted: Vec<String> = wanted.iter().map(|w| w.to_string()).collect();
    for name in &wanted {
        check_relative(name).map_err(Error::Config)?;
    }
    let dir = root.join(repo.folder_name());
    for _ in 0..MAX_ROUNDS {
        let lack = match check_local(&dir, repo, &wanted)? {
            Local::Complete(snapshot) => return Ok(snapshot),
            Local::Lacking(lack) => lack,
        };
        if offline || !cfg!(feature = "hub") {
            return Err(not_cached(repo, &lack, offline));
        }
        fetch(root, repo, lack.files)?;
    }
    Err(Error::BadFile {
        path: dir.display().to_string(),
        message: format!(
            "downloading {repo} left its snapshot incomplete after {MAX_ROUNDS} rounds (the revision \
             moves while downloading?); run {} and try again",
            download_command(repo, &wanted)
        ),
    })
}

/// Where the cache stands for one repo and wanted set.
enum Local {
    Complete(PathBuf),
    Lacking(Lack),
}

/// What the cache lacks: the path looked in, why it falls short, and the files to fetch (`None`: not
/// known until the repo's listing on the hub is read).
struct Lack {
    looked: PathBuf,
    why: String,
    files: Option<Vec<String>>,
}

fn check_local(dir: &Path, repo: &RepoId, wanted: &[String]) -> Result<Local> {
    let snapshot = match snapshot_dir(dir, repo)? {
        Ok(snapshot) => snapshot,
        Err((looked, why)) => {
            let files = (!wanted.is_empty()).then(|| wanted.to_vec());
            return Ok(Local::Lacking(Lack { looked, why, files }));
        }
    };
    let wanted = match wanted.is_empty() {
        true => wanted_files(&snapshot),
        false => wanted.to_vec(),
    };
    if wanted.is_empty() {
        let why = format!(
            "{repo}: the snapshot holds none of {SINGLE}, {INDEX}, {TORCH_BIN} or a single *.pth file"
        );
        return Ok(Local::Lacking(Lack {
            looked: snapshot,
            why,
            files: None,
        }));
    }
    let missing = missing_files(dir, &snapshot, &wanted)?;
    if missing.is_empty() {
        return Ok(Local::Complete(snapshot));
    }
    let why = format!("{repo}: the snapshot lacks {}", missing.join(", "));
    Ok(Local::Lacking(Lack {
        looked: snapshot,
        why,
        files: Some(missing),
    }))
}

/// The snapshot folder `repo`'s revision names, or the path looked in and why there is none. A
/// damaged cache (a ref that is no commit hash, a snapshot outside the repo's folder) is an error.
fn snapshot_dir(
    dir: &Path,
    repo: &RepoId,
) -> Result<std::result::Result<PathBuf, (PathBuf, String)>> {
    let rev = &repo.revision;
    let ref_path = dir.join("refs").join(rev);
    let commit = match std::fs::read_to_string(&ref_path) {
        Ok(text) if is_commit_hash(text.trim()) => text.trim().to_string(),
        Ok(text) => {
            return Err(bad(
                &ref_path,
                format!(
                    "holds {:?}, not a 40-hex commit hash, so the cache is damaged; delete this file and \
                     download again: {}",
                    text.chars().take(60).collect::<String>(),
                    download_command(repo, &[])
                ),
            ))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound && is_commit_hash(rev) => rev.clone(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let why = format!("{repo} is not in the hub cache (no refs/{rev})");
            return Ok(Err((dir.to_path_buf(), why)));
        }
        Err(e) => return Err(bad(&ref_path, format!("cannot read: {e}; check the cache's permissions"))),
    };
    let snapshot = dir.join("snapshots").join(&commit);
    if !snapshot.is_dir() {
        let why = match commit == *rev {
            true => format!("{repo}: no snapshot of commit {commit} in the hub cache"),
            false => format!(
                "{repo}: refs/{rev} names commit {commit}, whose snapshot folder is missing"
            ),
        };
        return Ok(Err((snapshot, why)));
    }
    inside(dir, &snapshot)?;
    Ok(Ok(snapshot))
}

/// The files of `wanted` the snapshot lacks, with the shards of any index json it holds.
fn missing_files(dir: &Path, snapshot: &Path, wanted: &[String]) -> Result<Vec<String>> {
    let mut names = wanted.to_vec();
    let mut missing = Vec::new();
    let mut i = 0;
    while i < names.len() {
        let name = names[i].clone();
        i += 1;
        let path = snapshot.join(&name);
        if std::fs::symlink_metadata(&path).is_err() {
            missing.push(name);
            continue;
        }
        inside(dir, &path)?;
        if name.ends_with(".index.json") {
            let parent = Path::new(&name).parent().unwrap_or(Path::new(""));
            for shard in index_shards(&path)? {
                let shard = parent.join(shard).to_string_lossy().into_owned();
                if !names.contains(&shard) {
                    names.push(shard);
                }
            }
        }
    }
    Ok(missing)
}

/// Checks that `path` (a snapshot folder or file, following the links into `blobs/`) resolves to a
/// file or folder inside the repo's cache folder `dir`.
fn inside(dir: &Path, path: &Path) -> Result<()> {
    let target = std::fs::canonicalize(path).map_err(|e| {
        bad(
            path,
            format!(
                "cannot follow this cache entry ({e}): its blob is gone, so the cache is damaged; delete \
                 it and download again"
            ),
        )
    })?;
    let home = std::fs::canonicalize(dir).map_err(|e| bad(dir, format!("cannot read: {e}")))?;
    if !target.starts_with(&home) {
        return Err(bad(
            path,
            format!(
                "resolves to {}, outside the repo's cache folder {}; refused. Delete the link and \
                 download the file again, or pass the file's own path instead of the repo id",
                target.display(),
                home.display()
            ),
        ));
    }
    Ok(())
}

/// A name taken from a caller or an index must stay inside the snapshot.
fn check_relative(name: &str) -> std::result::Result<(), String> {
    let path = Path::new(name);
    let normal = path.components().all(|c| matches!(c, Component::Normal(_)));
    match normal && !name.is_empty() {
        true => Ok(()),
        false => Err(format!(
            "hub file name {name:?} must be a path inside the repo (no leading `/`, no `..`); name the \
             file as the repo lists it, e.g. model.safetensors"
        )),
    }
}

/// The shard files of a `*.index.json` (`{"weight_map": {tensor: file}}`), each once, sorted.
fn index_shards(index: &Path) -> Result<Vec<String>> {
    let text =
        std::fs::read_to_string(index).map_err(|e| bad(index, format!("cannot read: {e}")))?;
    let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        bad(
            index,
            format!("not json ({e}); delete it and download again"),
        )
    })?;
    let map = json
        .get("weight_map")
        .and_then(|m| m.as_object())
        .ok_or_else(|| {
            bad(
                index,
                "has no \"weight_map\" object; is this a safetensors index? Download it again",
            )
        })?;
    let mut shards = Vec::new();
    for file in map.values() {
        let file = file.as_str().ok_or_else(|| {
            bad(
                index,
                "a weight_map value is not a file name; download it again",
            )
        })?;
        check_relative(file).map_err(|m| bad(index, m))?;
        shards.push(file.to_string());
    }
    shards.sort();
    shards.dedup();
    Ok(shards)
}

/// Which files of a snapshot folder a load wants: model.safetensors, else
/// model.safetensors.index.json and its shards, else pytorch_model.bin (each with config.json where
/// the folder has one), else the authors' encoder + depth pair (.pth or .safetensors), else the
/// single *.pth file. Empty when the folder holds none of these (or several .pth files).
pub fn wanted_files(snapshot: &Path) -> Vec<String> {
    let names: Vec<String> = std::fs::read_dir(snapshot)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|entry| entry.file_name().into_string().ok())
        .collect();
    let mut wanted = pick_weights(&names);
    if wanted.iter().any(|w| w == INDEX) {
        wanted.extend(index_shards(&snapshot.join(INDEX)).unwrap_or_default());
    }
    wanted
}

/// [`wanted_files`] over a list of file names (a snapshot's, or the repo's on the hub), shards aside.
fn pick_weights(names: &[String]) -> Vec<String> {
    let has = |n: &str| names.iter().any(|x| x == n);
    for weights in [SINGLE, INDEX, TORCH_BIN] {
        if has(weights) {
            // config.json where the repo has one (transformers); a dino-sd checkpoint has none.
            let config = has(CONFIG).then(|| CONFIG.to_string());
            return config.into_iter().chain([weights.to_string()]).collect();
        }
    }
    // The DINO-SD authors' runner folder: encoder and depth, as .pth or safetensors.
    for ext in ["pth", "safetensors"] {
        let pair = [format!("encoder.{ext}"), format!("depth.{ext}")];
        if pair.iter().all(|n| has(n)) {
            return pair.to_vec();
        }
    }
    let pth: Vec<&String> = names.iter().filter(|n| n.ends_with(".pth")).collect();
    match pth.as_slice() {
        [one] => vec![one.to_string()],
        _ => Vec::new(),
    }
}

/// A weights argument (a path or a repo id) as a local path, through [`cache_root`] and
/// `HF_HUB_OFFLINE`; see [`locate_in`].
pub fn locate(arg: &Path) -> Result<PathBuf> {
    locate_in(&cache_root(), offline_from_env(), arg)
}

/// A path that exists is returned as is. A repo id resolves through the cache at `root` to its
/// snapshot folder (safetensors, single or sharded, with config.json) or to its weights file
/// (pytorch_model.bin or a .pth). Anything else is an error naming both readings.
pub fn locate_in(root: &Path, offline: bool, arg: &Path) -> Result<PathBuf> {
    if arg.exists() {
        return Ok(arg.to_path_buf());
    }
    let text = arg.to_string_lossy();
    let neither = |detail: String| Error::BadFile {
        path: text.to_string(),
        message: format!(
            "no such file or hub repo id: no local file or folder of that name, and {detail}"
        ),
    };
    let Some(repo) = RepoId::parse(&text) else {
        return Err(neither(
            "not of the form ORG/NAME or ORG/NAME@REVISION (e.g. facebook/dinov2-small); check the spelling"
                .to_string(),
        ));
    };
    let snapshot = resolve_in(root, offline, &repo, &[]).map_err(|e| match e {
        Error::BadFile { path, message } => neither(format!("as a hub repo: {path}: {message}")),
        other => other,
    })?;
    let wanted = wanted_files(&snapshot);
    // A folder where the load reads several files or a config beside the weights; else the file.
    Ok(
        match wanted.len() != 1 || wanted.iter().any(|w| w == SINGLE || w == INDEX) {
            true => snapshot,
            false => snapshot.join(wanted.last().map_or("", |w| w.as_str())),
        },
    )
}

fn bad(path: &Path, message: impl Into<String>) -> Error {
    Error::BadFile {
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// `hf download ORG/NAME [FILE..] [--revision R]`, the command that fills the cache by hand, quoted,
/// with its older huggingface-cli spelling.
fn download_command(repo: &RepoId, files: &[String]) -> String {
    let mut args = repo.repo.clone();
    for file in files {
        args.push(' ');
        args.push_str(file);
    }
    if repo.revision != "main" {
        args.push_str(" --revision ");
        args.push_str(&repo.revision);
    }
    format!("`hf download {args}` (older huggingface_hub: `huggingface-cli download {args}`)")
}

fn not_cached(repo: &RepoId, lack: &Lack, offline: bool) -> Error {
    let command = download_command(repo, lack.files.as_deref().unwrap_or(&[]));
    let why_no_download = match offline {
        true => "HF_HUB_OFFLINE is set, so nothing is downloaded; unset it to let dino-sd download",
        false => "this build cannot download (the `hub` cargo feature is off); rebuild with it",
    };
    bad(
        &lack.looked,
        format!(
            "{}. Download it with {command}, or: {why_no_download}. If the files are in another \
             cache, set HF_HUB_CACHE to that folder",
            lack.why
        ),
    )
}

/// Downloads `files` (`None`: the weights the repo's hub listing offers) into the cache at `root`.
#[cfg(feature = "hub")]
fn fetch(root: &Path, repo: &RepoId, files: Option<Vec<String>>) -> Result<()> {
    use hf_hub::api::sync::ApiBuilder;
    let mut builder = ApiBuilder::from_cache(hf_hub::Cache::new(root.to_path_buf()));
    if let Some(endpoint) = std::env::var("HF_ENDPOINT").ok().filter(|e| !e.is_empty()) {
        builder = builder.with_endpoint(endpoint);
    }
    if let Some(token) = std::env::var("HF_TOKEN").ok().filter(|t| !t.is_empty()) {
        builder = builder.with_token(Some(token));
    }
    let failed = |what: &str, e: hf_hub::api::sync::ApiError| {
        bad(
            &root.join(repo.folder_name()),
            format!(
                "{what} {repo} from the hub failed: {e}. Check the repo id and the network; a gated or \
                 private repo needs HF_TOKEN. Or download by hand with {} and set HF_HUB_OFFLINE=1",
                download_command(repo, files.as_deref().unwrap_or(&[]))
            ),
        )
    };
    let api = builder.build().map_err(|e| failed("reaching", e))?;
    let remote = api.repo(hf_hub::Repo::with_revision(
        repo.repo.clone(),
        hf_hub::RepoType::Model,
        repo.revision.clone(),
    ));
    let files = match &files {
        Some(files) => files.clone(),
        None => remote_weights(repo, &remote.info().map_err(|e| failed("listing", e))?)?,
    };
    for file in &files {
        remote
            .download(file)
            .map_err(|e| failed(&format!("downloading {file} of"), e))?;
    }
    Ok(())
}

/// The weights a repo's hub listing offers, config.json only where the repo has one.
#[cfg(feature = "hub")]
fn remote_weights(repo: &RepoId, info: &hf_hub::api::RepoInfo) -> Result<Vec<String>> {
    let names: Vec<String> = info.siblings.iter().map(|s| s.rfilename.clone()).collect();
    let mut wanted = pick_weights(&names);
    wanted.retain(|w| names.contains(w));
    if wanted.is_empty() {
        return Err(Error::Config(format!(
            "hub repo {repo} holds none of {SINGLE}, {INDEX}, {TORCH_BIN} or a single *.pth file; pick a \
             repo with weights, or download the file you want and pass its path"
        )));
    }
    Ok(wanted)
}

#[cfg(not(feature = "hub"))]
fn fetch(root: &Path, repo: &RepoId, _files: Option<Vec<String>>) -> Result<()> {
    Err(bad(
        &root.join(repo.folder_name()),
        "this build cannot download (the `hub` cargo feature is off); rebuild with it",
    ))
}

#[cfg(test)]
mod tests;
