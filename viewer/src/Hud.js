/**
 * The overlay: connection state, agent selector, audio switch, live bars for the emotion
 * channels, the last sentence's magnitudes, and a message line for problems the user must see
 * (no matching morph targets, a model that failed to load).
 *
 * Events (`CustomEvent`): `agent` (`detail` is the chosen agent id), `audio` (`detail` is a
 * boolean, the switch's new state; fired from the click, so audio may start), `file` (`detail`
 * is the `File` chosen with "open model…").
 */
export class Hud extends EventTarget {

	/** The five emotions, in the order of the schemas package. */
	static EMOTIONS = [ 'happy', 'sad', 'angry', 'afraid', 'surprised' ];

	/** Most live bars shown for a rig without emotion-named targets (the most active ones). */
	static MAX_LIVE_BARS = 8;

	/**
	 * @param {HTMLElement} root element to build the overlay in.
	 */
	constructor( root ) {

		super();
		this.root = root;
		root.innerHTML = `
			<section class="panel" aria-label="connection">
				<h1>emomorph</h1>
				<p class="status"><span class="dot"></span><span class="state">starting</span></p>
				<label class="agent-row">agent <select class="agent"></select></label>
				<p class="detail"><span class="profile"></span></p>
				<label class="audio-switch"><input type="checkbox" class="audio"> play audio</label>
				<label class="open-file" title="or drop a .glb, .gltf or .vrm file on the page; it is read here, not uploaded">open model…
					<input type="file" class="file" accept=".glb,.gltf,.vrm" hidden></label>
			</section>
			<section class="panel bars" aria-label="expression">
				<h2>live</h2>
				<div class="live"></div>
				<h2>last sentence <span class="sentence-id"></span></h2>
				<div class="sentence"></div>
			</section>
			<p class="message" role="alert" hidden></p>`;
		this.stateText = root.querySelector( '.state' );
		this.agentSelect = root.querySelector( '.agent' );
		this.profileText = root.querySelector( '.profile' );
		this.audioBox = root.querySelector( '.audio' );
		this.liveBox = root.querySelector( '.live' );
		this.sentenceBox = root.querySelector( '.sentence' );
		this.sentenceId = root.querySelector( '.sentence-id' );
		this.messageBox = root.querySelector( '.message' );
		this.fileInput = root.querySelector( '.file' );
		this.fileInput.addEventListener( 'change', () => {

			const file = this.fileInput.files?.[ 0 ];
			if ( file ) this.dispatchEvent( new CustomEvent( 'file', { detail: file } ) );
			this.fileInput.value = '';

		} );

		/** @type {Map<string, {fill: HTMLElement, value: HTMLElement}>} */
		this.sentenceBars = new Map();
		for ( const emotion of Hud.EMOTIONS ) this.sentenceBars.set( emotion, this.addBar( this.sentenceBox, emotion ) );
		/** @type {Array<{index: number, fill: HTMLElement, value: HTMLElement, label: HTMLElement}>} */
		this.liveBars = [];
		/** @type {string[]} */
		this.rigTargets = [];
		/** @type {boolean} rig has emotion-named channels, shown as they are. */
		this.emotionRig = false;

		this.agentSelect.addEventListener( 'change', () => {

			this.dispatchEvent( new CustomEvent( 'agent', { detail: this.agentSelect.value } ) );

		} );
		this.audioBox.addEventListener( 'change', () => {

			this.dispatchEvent( new CustomEvent( 'audio', { detail: this.audioBox.checked } ) );

		} );

	}

	/**
	 * @private
	 * @param {HTMLElement} box
	 * @param {string} name
	 */
	addBar( box, name ) {

		const row = document.createElement( 'div' );
		row.className = 'bar';
		row.innerHTML = '<span class="label"></span><span class="track"><span class="fill"></span></span><span class="value">0.00</span>';
		row.querySelector( '.label' ).textContent = name;
		row.dataset.name = name;
		box.appendChild( row );
		return { fill: row.querySelector( '.fill' ), value: row.querySelector( '.value' ), label: row.querySelector( '.label' ) };

	}

	/**
	 * Shows the connection state.
	 *
	 * @param {string} state `connecting`, `open`, `live`, `reconnecting`, `closed`.
	 * @param {number} [retryIn] seconds until the next attempt, when reconnecting.
	 */
	setState( state, retryIn = 0 ) {

		this.root.dataset.state = state;
		this.stateText.textContent = state === 'reconnecting' ? `reconnecting in ${ retryIn.toFixed( 1 ) } s` : state;

	}

	/**
	 * Fills the agent selector.
	 *
	 * @param {string[]} agents active agents.
	 * @param {string} current the agent being shown (added when not in the list).
	 */
	setAgents( agents, current ) {

		const names = agents.includes( current ) ? agents : [ current, ...agents ];
		this.agentSelect.replaceChildren( ...names.map( ( name ) => new Option( name, name, false, name === current ) ) );

	}

	/**
	 * Sets up live bars for a rig: its emotion channels when it has them (the `emotion` profile),
	 * otherwise the most active of its targets.
	 *
	 * @param {{profile: string, targets: string[]}} rig
	 * @param {string[]} bound the rig targets the model has.
	 */
	setRig( rig, bound ) {

		this.profileText.textContent = `profile ${ rig.profile } · ${ bound.length } of ${ rig.targets.length } targets on the model`;
		this.rigTargets = rig.targets;
		const channels = [ ...Hud.EMOTIONS, 'mouthOpen' ];
		this.emotionRig = channels.some( ( name ) => rig.targets.includes( name ) );
		this.liveBox.replaceChildren();
		this.liveBars = [];
		const count = this.emotionRig ? rig.targets.length : Math.min( Hud.MAX_LIVE_BARS, rig.targets.length );
		for ( let i = 0; i < count; i ++ ) {

			const bar = this.addBar( this.liveBox, this.emotionRig ? rig.targets[ i ] : '' );
			this.liveBars.push( { index: i, ...bar } );

		}

	}

	/**
	 * Updates the live bars (call once per displayed frame).
	 *
	 * @param {ArrayLike<number>} weights in rig order.
	 */
	setWeights( weights ) {

		let order = this.liveBars.map( ( bar ) => bar.index );
		if ( ! this.emotionRig ) {

			// Show the strongest targets; ties keep rig order so bars do not flicker at rest.
			order = Array.from( weights, ( _, i ) => i ).sort( ( a, b ) => weights[ b ] - weights[ a ] || a - b ).slice( 0, this.liveBars.length );

		}

		this.liveBars.forEach( ( bar, slot ) => {

			const index = order[ slot ];
			const value = weights[ index ] ?? 0;
			if ( ! this.emotionRig ) {

				// Exporter prefixes (`blendShape1.`, `Face.`) crowd out the part that says what moves.
				const name = this.rigTargets[ index ] ?? '';
				bar.label.textContent = name.replace( /^.*[.|](?=[^.|]{2,})/, '' );
				bar.label.title = name;

			}
			bar.fill.style.width = `${ ( value * 100 ).toFixed( 1 ) }%`;
			bar.value.textContent = value.toFixed( 2 );

		} );

	}

	/**
	 * Shows a sentence's magnitudes.
	 *
	 * @param {{utterance: string, sentence: number, magnitudes: Object<string, number>}} message
	 */
	setSentence( message ) {

		this.sentenceId.textContent = `${ message.utterance } #${ message.sentence }`;
		for ( const [ emotion, bar ] of this.sentenceBars ) {

			const value = Number( message.magnitudes[ emotion ] ) || 0;
			bar.fill.style.width = `${ ( value * 100 ).toFixed( 1 ) }%`;
			bar.value.textContent = value.toFixed( 2 );

		}

	}

	/**
	 * Shows a message to the user, or hides it.
	 *
	 * @param {string|null} text
	 * @param {string} [kind] a tag for styling and tests (`no-targets`, `load-error`).
	 */
	showMessage( text, kind = '' ) {

		this.messageBox.hidden = text === null;
		this.messageBox.textContent = text ?? '';
		this.messageBox.dataset.kind = text === null ? '' : kind;

	}

	/** @param {boolean} on */
	setAudio( on ) {

		this.audioBox.checked = on;

	}

}
