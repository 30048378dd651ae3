use super::*;

fn encoder() -> SentenceEncoder {
    SentenceEncoder::load().expect("all-MiniLM-L6-v2 (run deploy/setup.sh)")
}

#[test]
fn paraphrases_score_far_above_unrelated_sentences() {
    let enc = encoder();
    let texts = [
        "a person walks forward slowly",
        "someone is slowly walking ahead",
        "the stock market fell sharply today",
        "a man raises his left hand and waves",
        "a person waves with the left hand",
    ];
    let e = enc.encode(&texts).unwrap();
    for v in &e {
        assert_eq!(v.len(), DIM);
        let norm: f32 = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-4, "unit length, got {norm}");
    }
    let walk = cosine(&e[0], &e[1]);
    let wave = cosine(&e[3], &e[4]);
    let unrelated = cosine(&e[0], &e[2]);
    let across = cosine(&e[0], &e[4]);
    assert!(walk > 0.7 && wave > 0.7, "paraphrases: {walk}, {wave}");
    assert!(unrelated < 0.2, "walking vs the stock market: {unrelated}");
    assert!(
        walk > across + 0.2,
        "walk paraphrase {walk} vs waving {across}"
    );
}

#[test]
fn a_batch_embeds_each_text_as_it_would_alone() {
    let enc = encoder();
    let long = "a person jumps forward, lands, turns around and walks back while waving";
    let batch = enc.encode(&["kick", long]).unwrap();
    let alone = enc.encode(&["kick"]).unwrap();
    let diff: f32 = batch[0]
        .iter()
        .zip(&alone[0])
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(diff < 1e-5, "padding changed the embedding by {diff}");
}

#[test]
fn the_cache_encodes_each_text_once_and_is_keyed_by_model() {
    let enc = encoder();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("emb.safetensors");
    let mut cache = EmbeddingCache::open(&path, enc.model_hash()).unwrap();
    let first = cache.embed(&enc, &["squat", "bow", "squat"]).unwrap();
    assert_eq!(cache.len(), 2);
    assert_eq!(first[0], first[2]);
    let reopened = EmbeddingCache::open(&path, enc.model_hash()).unwrap();
    assert_eq!(reopened.len(), 2);
    assert_eq!(reopened.get("bow").unwrap(), &first[1]);
    let other = EmbeddingCache::open(&path, "another-model").unwrap();
    assert!(other.is_empty(), "another model's cache is not used");
    std::fs::write(&path, b"not a safetensors file").unwrap();
    let err = EmbeddingCache::open(&path, enc.model_hash()).unwrap_err();
    assert!(err.to_string().contains("emb.safetensors"), "{err}");
}

#[test]
fn the_token_outputs_average_to_the_pooled_embedding() {
    let enc = encoder();
    let texts = ["kick", "a person raises the left hand, then the right one"];
    let pooled = enc.encode(&texts).unwrap();
    let tokens = enc.encode_tokens(&texts).unwrap();
    // `[CLS] kick [SEP]`: three rows; the long text has many more, none of them padding.
    assert_eq!(tokens[0].len(), 3 * DIM);
    assert!(tokens[1].len() > 10 * DIM && tokens[1].len().is_multiple_of(DIM));
    for (p, t) in pooled.iter().zip(&tokens) {
        let n = t.len() / DIM;
        let mut mean = vec![0f32; DIM];
        for row in t.chunks_exact(DIM) {
            mean.iter_mut()
                .zip(row)
                .for_each(|(m, x)| *m += x / n as f32);
        }
        assert!(cosine(&mean, p) > 0.9999, "{}", cosine(&mean, p));
    }
    // Encoded alone, the short text's rows are the same: padding in its batch changed nothing.
    let alone = enc.encode_tokens(&texts[..1]).unwrap();
    let diff = alone[0]
        .iter()
        .zip(&tokens[0])
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(diff < 1e-4, "{diff}");
    // One pass gives both, as the two calls do.
    let both = enc.encode_with_tokens(&texts).unwrap();
    for ((p, t), (bp, bt)) in pooled.iter().zip(&tokens).zip(&both) {
        assert_eq!((p, t), (bp, bt));
    }
}

#[test]
fn the_token_cache_keeps_each_texts_rows() {
    let enc = encoder();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("emb.tokens.safetensors");
    let mut cache = EmbeddingCache::open_tokens(&path, enc.model_hash()).unwrap();
    let first = cache.embed(&enc, &["squat", "bow low", "squat"]).unwrap();
    assert_eq!((first[0].len(), first[1].len()), (3 * DIM, 4 * DIM));
    let reopened = EmbeddingCache::open_tokens(&path, enc.model_hash()).unwrap();
    assert_eq!(reopened.get("bow low").unwrap(), &first[1]);
    assert_eq!(reopened.get("squat").unwrap(), &first[0]);
    // Read as a pooled cache, its rows do not fit one a text: refused, naming the file.
    let err = EmbeddingCache::open(&path, enc.model_hash()).unwrap_err();
    assert!(err.to_string().contains("emb.tokens.safetensors"), "{err}");
    assert_eq!(
        tokens_path(std::path::Path::new("c/embeddings.safetensors")),
        std::path::Path::new("c/embeddings.tokens.safetensors")
    );
    // What a network reading 3 token rows gets: the pooled embedding, each text's first 3 rows
    // (a text with fewer keeps its own); one reading none leaves the token cache alone.
    let pooled_path = dir.path().join("corpus.safetensors");
    let rows = embed_cached_rows(&pooled_path, &["squat", "bow low"], 3).unwrap();
    let pooled = enc.encode(&["squat", "bow low"]).unwrap();
    let all = enc.encode_tokens(&["squat", "bow low"]).unwrap();
    // (Batched differently, the numbers agree to the padding's rounding.)
    let close = |a: &[f32], b: &[f32]| {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4)
    };
    for ((p, t), (want_p, want_t)) in rows.iter().zip(pooled.iter().zip(&all)) {
        assert!(close(p, want_p));
        assert!(close(t, &want_t[..3 * DIM]), "{} numbers", t.len());
    }
    // Caches that each lack a different text: both are completed (and saved), the cached rows
    // kept as they were.
    let half = dir.path().join("half.safetensors");
    let cached = embed_cached(&half, &["squat"]).unwrap();
    let mut kept = EmbeddingCache::open_tokens(&tokens_path(&half), enc.model_hash()).unwrap();
    let bow = kept.embed(&enc, &["bow low"]).unwrap();
    let rows = embed_cached_rows(&half, &["bow low", "squat"], 8).unwrap();
    assert_eq!(rows[1].0, cached[0]);
    assert_eq!(rows[0].1, bow[0]);
    assert!(close(&rows[0].0, &pooled[1]) && close(&rows[1].1, &all[0]));
    let pooled_cache = EmbeddingCache::open(&half, enc.model_hash()).unwrap();
    let token_cache = EmbeddingCache::open_tokens(&tokens_path(&half), enc.model_hash()).unwrap();
    assert_eq!((pooled_cache.len(), token_cache.len()), (2, 2));
    assert_eq!(pooled_cache.get("bow low").unwrap(), &rows[0].0);
    assert_eq!(token_cache.get("squat").unwrap(), &rows[1].1);
    let alone = dir.path().join("alone.safetensors");
    let rows = embed_cached_rows(&alone, &["squat"], 0).unwrap();
    assert!(rows[0].1.is_empty() && close(&rows[0].0, &pooled[0]));
    assert!(alone.is_file() && !tokens_path(&alone).exists());
}
