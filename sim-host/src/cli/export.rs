//! `export`: the int8 model file, its metadata and summary.

use super::*;
use anyhow::{bail, Context, Result};
use sim_host::eval::evaluate::{evaluate, Records};
use sim_host::output::{write_atomic, write_text};
use sim_host::policy::LearnedPolicy;
use sim_host::policy::QuantizedPolicy;
use sim_host::world::settings::SimConfig;
use std::path::Path;

/// Observations the f32 policy meets in `episodes` episodes of `seed`.
pub(crate) fn export(
    run: &Path,
    out: &Path,
    calibration: u64,
    agreement: u64,
    eval_episodes: u64,
    sign: Option<&Path>,
) -> Result<()> {
    use sha2::Digest;
    check_out_file(out)?;
    // The key is read before the long work, so a wrong path fails at once.
    let signer = sign
        .map(sim_host::policy::model_keys::read_secret_key)
        .transpose()?;
    let settings = SimConfig::load(&run.join("config.toml"))?;
    let text = std::fs::read_to_string(run.join("checkpoint.json"))
        .with_context(|| format!("{} is not a training run", run.display()))?;
    let checkpoint: serde_json::Value = serde_json::from_str(&text)?;
    // A validated run ships its best weights, as `train` evaluated them.
    let weights = serde_json::from_str::<sim_host::learn::train::Checkpoint>(&text)
        .with_context(|| format!("malformed {}/checkpoint.json", run.display()))?
        .shipped_weights(run);
    println!("exporting {}", weights.display());
    let folded = sim_host::learn::export::FoldedNet::load(&weights)?;
    let mut f32_policy = LearnedPolicy::load(&weights, &settings)?;
    if f32_policy.ablation != sim_host::policy::ablation::Ablation::None {
        bail!(
            "{} was trained with --ablate {}: the device computes the full observation, so it cannot be exported",
            run.display(),
            f32_policy.ablation.label()
        );
    }
    use sim_host::learn::export::{agreement as measure_agreement, record_states, WeightRounding};
    println!("recording {calibration} calibration episodes");
    let calibration_states = record_states(&settings, &mut f32_policy, 5000, calibration)?;
    let (bytes, (rounding_before, rounding_after)) = sim_host::learn::export::quantize(
        &folded,
        &calibration_states,
        f32_policy.target_estimate,
        WeightRounding::Adaptive,
    )?;
    println!("adaptive rounding of fc1 and fc2: agreement on the calibration states {rounding_before:.2}% → {rounding_after:.2}%");
    let aligned = sim_host::policy::model_bytes::ModelBytes::new(&bytes);
    let model = firmware_core::model::Model::parse(aligned.as_bytes())
        .map_err(|e| anyhow::anyhow!("exported model does not parse: {e}"))?;
    let qnet = firmware_core::qnet::QNet::new(model);

    println!("comparing int8 and f32 on {agreement} episodes of recorded states");
    let states = record_states(&settings, &mut f32_policy, 6000, agreement)?;
    let measured = measure_agreement(&mut f32_policy, &folded, &bytes, &states)?;
    let (agreement_pct, folded_pct) = (measured.int8_pct, measured.folded_pct);
    println!("argmax agreement int8/f32: {agreement_pct:.2}% of {} states (folded f32: {folded_pct:.2}%)", states.len());

    let mut int8_policy =
        QuantizedPolicy::new("TF-DDQN int8", bytes.clone(), settings.core(), None)
            .map_err(|e| anyhow::anyhow!("exported model fails its self-test: {e}"))?;
    let bar = progress(2 * eval_episodes);
    let f32_eval = evaluate(
        &settings,
        &mut f32_policy,
        &[7000],
        eval_episodes,
        Records::Drop,
        |_| bar.inc(1),
    )?;
    let int8_eval = evaluate(
        &settings,
        &mut int8_policy,
        &[7000],
        eval_episodes,
        Records::Drop,
        |_| bar.inc(1),
    )?;
    bar.finish_and_clear();

    let git = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map_or("unknown".into(), |o| {
            String::from_utf8_lossy(&o.stdout).trim().to_string()
        });
    let (bytes, signed_by) = match &signer {
        Some(key) => (
            sim_host::policy::model_keys::sign(&bytes, key)?,
            Some(public_hex(key)?),
        ),
        None => (bytes, None),
    };
    let sha256 = format!("{:x}", sha2::Sha256::digest(&bytes));
    let metadata = serde_json::json!({
        "file": out.file_name().map(|f| f.to_string_lossy().to_string()),
        "format_version": firmware_core::model::FORMAT_VERSION,
        "calibration_episodes": calibration,
        "signed_by": signed_by,
        "bytes": bytes.len(),
        "sha256": sha256,
        "git_revision": git,
        "run": run.display().to_string(),
        "training": checkpoint,
        "config": settings.raw(),
        "network": {
            "parameters": sim_host::policy::qnet::parameter_count(),
            "macs_per_forward": sim_host::policy::qnet::macs_per_forward(),
            "weight_bytes": qnet.model().weight_bytes(),
            "arena_bytes": firmware_core::qnet::ARENA_BYTES,
            "controller_bytes": std::mem::size_of::<firmware_core::controller::Controller<'static>>(),
        },
        "agreement": {
            "adaptive_rounding_calibration_pct": [rounding_before, rounding_after],
            "states": states.len(),
            "int8_vs_f32_argmax_pct": agreement_pct,
            "folded_f32_vs_f32_argmax_pct": folded_pct,
        },
        "evaluation": {
            "seed": 7000,
            "episodes": eval_episodes,
            "f32": f32_eval.summary,
            "int8": int8_eval.summary,
            "delta_time_pct": int8_eval.summary.time_pct.mean - f32_eval.summary.time_pct.mean,
            "delta_dis": int8_eval.summary.dis.mean - f32_eval.summary.dis.mean,
        },
    });
    let summary = model_summary(&metadata, out)?;
    write_atomic(out, |w| Ok(w.write_all(&bytes)?))?;
    write_text(
        &out.with_extension("json"),
        &serde_json::to_string_pretty(&metadata)?,
    )?;
    write_text(&out.with_extension("md"), &summary)?;
    println!(
        "f32: TIME {:.1}% DIS {:.1}; int8: TIME {:.1}% DIS {:.1}",
        f32_eval.summary.time_pct.mean,
        f32_eval.summary.dis.mean,
        int8_eval.summary.time_pct.mean,
        int8_eval.summary.dis.mean
    );
    println!(
        "wrote {} ({} bytes, sha256 {sha256})",
        out.display(),
        bytes.len()
    );
    Ok(())
}

/// Whether a controller of the default configuration loads `bytes` (at a
/// 4-byte boundary): the file parses, its digests match and its
/// self-tests pass.
fn passes_self_tests(bytes: &[u8]) -> Result<()> {
    let config = firmware_core::config::Config::default()
        .validate()
        .map_err(|e| anyhow::anyhow!("default configuration: {e:?}"))?;
    firmware_core::controller::Controller::new(
        bytes,
        &config,
        firmware_core::geometry::ObstacleMap::new(),
    )
    .map(|_| ())
    .map_err(|e| anyhow::anyhow!("{e}"))
}

/// The public key of `key`, as hex.
fn public_hex(key: &ed25519_dalek::SigningKey) -> Result<String> {
    let public =
        firmware_core::model_signature::ModelKey::from_bytes(&key.verifying_key().to_bytes())
            .map_err(|e| anyhow::anyhow!("the signing key: {e}"))?;
    Ok(sim_host::policy::model_keys::hex(&public))
}

/// `keygen`: a new key pair for signing models.
pub(crate) fn keygen(out: &Path) -> Result<()> {
    check_out_file(out)?;
    let public = sim_host::policy::model_keys::generate(out)?;
    println!(
        "wrote {} (secret: keep it off the aircraft) and {} (public key {})",
        out.display(),
        sim_host::policy::model_keys::public_key_path(out).display(),
        sim_host::policy::model_keys::hex(&public)
    );
    Ok(())
}

/// `sign-model`: `model` signed with the secret key `key`, written to `out`
/// once the signed file passes its self-tests and verifies.
pub(crate) fn sign_model(model: &Path, key: &Path, out: &Path) -> Result<()> {
    use sha2::Digest;
    use sim_host::policy::model_bytes::{read_model, ModelBytes};
    use sim_host::policy::model_keys;
    if model == out {
        bail!("--out must differ from --model: the original is kept");
    }
    check_out_file(out)?;
    let secret = model_keys::read_secret_key(key)?;
    let bytes = read_model(model, "--model")?;
    let signed = model_keys::sign(&bytes, &secret)
        .with_context(|| format!("cannot sign {}", model.display()))?;
    let aligned = ModelBytes::new(&signed);
    passes_self_tests(aligned.as_bytes())
        .with_context(|| format!("{} fails its self-tests", model.display()))?;
    let public =
        firmware_core::model_signature::ModelKey::from_bytes(&secret.verifying_key().to_bytes())
            .map_err(|e| anyhow::anyhow!("the signing key: {e}"))?;
    model_keys::verify(aligned.as_bytes(), &public, out)?;
    write_atomic(out, |w| Ok(w.write_all(&signed)?))?;
    println!(
        "wrote {} ({} bytes, sha256 {:x}), signed by public key {}",
        out.display(),
        signed.len(),
        sha2::Sha256::digest(&signed),
        model_keys::hex(&public)
    );
    Ok(())
}

/// The `.md` summary of a model file beside `out`, from its metadata: the
/// export's command, the file, the network, agreement and evaluation (and
/// the file it was upgraded from).
fn model_summary(meta: &serde_json::Value, out: &Path) -> Result<String> {
    use serde_json::Value;
    let field = |path: &str| -> Result<&Value> {
        meta.pointer(path)
            .with_context(|| format!("the model's metadata has no {path}"))
    };
    let number = |path: &str| -> Result<f64> {
        field(path)?
            .as_f64()
            .with_context(|| format!("the model's metadata {path} is not a number"))
    };
    let text = |path: &str| -> Result<String> {
        Ok(match field(path)? {
            Value::String(s) => s.clone(),
            other => other.to_string(),
        })
    };
    let sha256 = text("/sha256")?;
    let (sha_head, sha_tail) = (
        sha256.get(..8).unwrap_or(&sha256),
        sha256.get(sha256.len().saturating_sub(7)..).unwrap_or(""),
    );
    let calibration = match meta.get("calibration_episodes").and_then(Value::as_u64) {
        Some(n) => format!(" ({n} calibration episodes)"),
        None => String::new(),
    };
    let agreement_pct = number("/agreement/int8_vs_f32_argmax_pct")?;
    let (ft, ftc) = (
        number("/evaluation/f32/time_pct/mean")?,
        number("/evaluation/f32/time_pct/ci95")?,
    );
    let (qt, qtc) = (
        number("/evaluation/int8/time_pct/mean")?,
        number("/evaluation/int8/time_pct/ci95")?,
    );
    let met = |ok: bool| if ok { "met" } else { "not met" };
    let json = out.with_extension("json");
    let format = text("/format_version")?;
    let mut summary = match meta.get("upgraded_from") {
        None => format!(
            "`sim-host export --run {run} --out {out}`{calibration}, metadata in [{json}]({json}).\n\n",
            run = text("/run")?,
            out = out.display(),
            json = json.display(),
        ),
        Some(old) => format!(
            "The export of training run `{run}`{calibration}, brought from format {old_format} \
             to format {format} by `sim-host upgrade-model` (the same network, bit for bit), \
             metadata in [{json}]({json}).\n\n",
            run = text("/run")?,
            old_format = old.get("format_version").map_or("?".into(), Value::to_string),
            json = json.display(),
        ),
    };
    summary += &format!(
        "| what | value | goal |\n|---|---|---|\n\
         | file | {bytes} bytes, format {format}, sha256 `{sha_head}…{sha_tail}` | |\n",
        bytes = text("/bytes")?,
    );
    if let Some(key) = meta.get("signed_by").and_then(Value::as_str) {
        summary += &format!("| signed by | Ed25519 public key `{key}` | |\n");
    }
    summary += &format!(
        "| parameters / MACs per forward | {params} / {macs} | |\n\
         | weight bytes (int16; int8 in conv1 and conv2) / activation arena | {weights} / {arena} | |\n\
         | int8 vs f32 argmax agreement | {agreement_pct:.2}% of {states} recorded states (seed 6000) | ≥ 99.5%: {agreement_met} |\n\
         | adaptive rounding of fc1 and fc2 (on the calibration states) | {rounding_before:.2}% → {rounding_after:.2}% | |\n\
         | TIME %, f32 → int8 ({episodes} episodes, seed {seed}) | {ft:.1} ± {ftc:.1} → {qt:.1} ± {qtc:.1} | int8 within f32's CI: {time_met} |\n\
         | DIS m, f32 → int8 | {fd:.1} ± {fdc:.1} → {qd:.1} ± {qdc:.1} | |\n",
        params = text("/network/parameters")?,
        macs = text("/network/macs_per_forward")?,
        weights = text("/network/weight_bytes")?,
        arena = text("/network/arena_bytes")?,
        states = text("/agreement/states")?,
        agreement_met = met(agreement_pct >= 99.5),
        rounding_before = number("/agreement/adaptive_rounding_calibration_pct/0")?,
        rounding_after = number("/agreement/adaptive_rounding_calibration_pct/1")?,
        episodes = text("/evaluation/episodes")?,
        seed = text("/evaluation/seed")?,
        time_met = met((qt - ft).abs() <= ftc),
        fd = number("/evaluation/f32/dis/mean")?,
        fdc = number("/evaluation/f32/dis/ci95")?,
        qd = number("/evaluation/int8/dis/mean")?,
        qdc = number("/evaluation/int8/dis/ci95")?,
    );
    Ok(summary)
}

/// `upgrade-model`: a format 2 to 5 file in the current format (the same
/// network, bit for bit), its metadata carried over with the new size and
/// hash.
pub(crate) fn upgrade_model(model: &Path, out: &Path) -> Result<()> {
    use sha2::Digest;
    if model == out {
        bail!("--out must differ from --model: the original is kept until the upgrade is checked");
    }
    check_out_file(out)?;
    let old = std::fs::read(model).with_context(|| format!("cannot read {}", model.display()))?;
    let (bytes, old_format) = sim_host::learn::export::upgrade(&old)
        .with_context(|| format!("cannot upgrade {}", model.display()))?;
    let aligned = sim_host::policy::model_bytes::ModelBytes::new(&bytes);
    passes_self_tests(aligned.as_bytes()).context("the upgraded file fails its self-tests")?;
    let sha256 = format!("{:x}", sha2::Sha256::digest(&bytes));
    let metadata = model.with_extension("json");
    if metadata.exists() {
        let text = std::fs::read_to_string(&metadata)?;
        let mut meta: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("malformed {}", metadata.display()))?;
        let old_sha = format!("{:x}", sha2::Sha256::digest(&old));
        meta["file"] = out.file_name().map(|f| f.to_string_lossy()).into();
        meta["format_version"] = firmware_core::model::FORMAT_VERSION.into();
        meta["sha256"] = sha256.clone().into();
        meta["bytes"] = bytes.len().into();
        if let Ok(model) = firmware_core::model::Model::parse(aligned.as_bytes()) {
            meta["network"]["weight_bytes"] = model.weight_bytes().into();
        }
        meta["upgraded_from"] =
            serde_json::json!({ "format_version": old_format, "sha256": old_sha });
        let summary = model_summary(&meta, out)?;
        write_text(
            &out.with_extension("json"),
            &serde_json::to_string_pretty(&meta)?,
        )?;
        write_text(&out.with_extension("md"), &summary)?;
    }
    write_atomic(out, |w| Ok(w.write_all(&bytes)?))?;
    println!(
        "wrote {} (format {}, sha256 {sha256})",
        out.display(),
        firmware_core::model::FORMAT_VERSION
    );
    Ok(())
}
